//! [`FleetEvents`]: the events of vehicles that came in on shard keys, on
//! `{prefix}/v1/shards/*/events` (ordinary `Event`s: each names its vehicle).

use sideslip_proto::keys::{KeyTarget, ShardChannel};
use sideslip_proto::{Event, Keys, VehicleId};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample as ZenohSample, SampleKind};

use crate::client::Client;
use crate::error::{Error, Result};
use crate::subscription::RECEIVE_LIMITS;

/// A subscription to the events of every shard. Dropping it undeclares it.
pub struct FleetEvents {
    /// Plain: events carry no sequence numbers (see `crate::subscription`).
    subscriber: Subscriber<FifoChannelHandler<ZenohSample>>,
    keys: Keys,
}

impl FleetEvents {
    /// Events queued before [`FleetEvents::recv`] takes them.
    pub const CAPACITY: usize = 4096;

    /// Subscribes to `{prefix}/v1/shards/*/events` on `client`'s session.
    pub async fn new(client: &Client) -> Result<FleetEvents> {
        let key = client.keys().all_shards(ShardChannel::Events);
        let subscriber = client
            .session()
            .declare_subscriber(key.clone())
            .with(FifoChannel::new(Self::CAPACITY))
            .await
            .map_err(|e| Error::zenoh(format!("subscribing to {key}"), e))?;
        Ok(FleetEvents {
            subscriber,
            keys: client.keys().clone(),
        })
    }

    /// The next event and its vehicle; `None` once the session is closed.
    /// An event that cannot be decoded, that names an invalid vehicle id or
    /// that arrives on another key is an `Err`; the stream goes on.
    pub async fn recv(&self) -> Option<Result<(VehicleId, Event)>> {
        loop {
            let sample = self.subscriber.recv_async().await.ok()?;
            if sample.kind() == SampleKind::Put {
                return Some(self.decode(&sample));
            }
        }
    }

    fn decode(&self, sample: &ZenohSample) -> Result<(VehicleId, Event)> {
        let key = sample.key_expr().as_str();
        let unexpected = |detail: String| Error::UnexpectedKey {
            key: key.to_owned(),
            detail,
        };
        match self.keys.parse(key) {
            Ok(KeyTarget::Shard {
                channel: ShardChannel::Events,
                ..
            }) => {}
            Ok(_) => return Err(unexpected("expected a shard's `events` key".to_owned())),
            Err(e) => return Err(unexpected(e.to_string())),
        }
        let event: Event = RECEIVE_LIMITS
            .decode(&sample.payload().to_bytes(), &sample.encoding().to_string())
            .map_err(|source| Error::Decode {
                key: key.to_owned(),
                source,
            })?;
        let vehicle = VehicleId::new(event.vehicle_id.clone())
            .map_err(|e| unexpected(format!("the event names an invalid vehicle id: {e}")))?;
        Ok((vehicle, event))
    }
}
