//! Recoverable estimates (`docs/PROTOCOL.md` §1.1): each vehicle's estimate
//! batches carry one source id and consecutive sequence numbers, and the
//! service resends the batches a recovery query asks for, byte for byte,
//! on the vehicle's estimates key. (The router-restart test in
//! `cli/tests/router_restart.rs` covers the samples' side end to end.)

use sideslip_proto::Codec;
use sideslip_service::serve::Server;
use zenoh::query::{ConsolidationMode, ReplyKeyExpr};
use zenoh::session::EntityGlobalId;

use crate::common::*;

/// One estimates message: key, payload, source id and sequence number.
type Sequenced = (String, Vec<u8>, Option<(EntityGlobalId, u32)>);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estimates_are_sequenced_and_resent_on_a_recovery_query() {
    let dir = TempDir::new("recovery");
    let port = free_port();
    let server = Server::start(server_config(port, &dir.path("state.redb")))
        .await
        .expect("start");
    let client = Client::connect(port, "test-1").await;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<Sequenced>();
    let _subscriber = client
        .session
        .declare_subscriber("sideslip/v1/vehicles/*/estimates")
        .callback(move |s| {
            let info = s.source_info().map(|i| (*i.source_id(), i.source_sn()));
            let _ = tx.send((
                s.key_expr().to_string(),
                s.payload().to_bytes().into_owned(),
                info,
            ));
        })
        .await
        .expect("subscriber");
    client.status().await;
    let (id, samples) = simulated_fleet(1).remove(0);
    client.put_all(&id, &samples[..50], 10, Codec::Postcard).await;
    let mut got = Vec::new();
    while got.len() < 5 {
        let message = tokio::time::timeout(TIMEOUT, rx.recv())
            .await
            .expect("in time")
            .expect("open");
        got.push(message);
    }
    let (source, _) = got[0].2.expect("a source id and sequence number");
    let sequence: Vec<_> = got.iter().map(|m| m.2).collect();
    assert_eq!(sequence, (0..5).map(|sn| Some((source, sn))).collect::<Vec<_>>());

    // What an advanced subscriber asks after a gap (every reply kept: they
    // share one key).
    let selector = format!(
        "{}/@adv/*/{}/{}/**?_sn=1..3",
        got[0].0,
        source.zid().into_keyexpr(),
        source.eid()
    );
    let replies = client
        .session
        .get(selector)
        .accept_replies(ReplyKeyExpr::Any)
        .consolidation(ConsolidationMode::None)
        .timeout(TIMEOUT)
        .await
        .expect("get");
    let mut resent: Vec<Sequenced> = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let s = reply.result().expect("a sample, not an error");
        let info = s.source_info().map(|i| (*i.source_id(), i.source_sn()));
        resent.push((
            s.key_expr().to_string(),
            s.payload().to_bytes().into_owned(),
            info,
        ));
    }
    assert_eq!(resent, got[1..=3].to_vec(), "batches 1 to 3, as first sent");
    server.shutdown().await.expect("shutdown");
}
