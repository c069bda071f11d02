//! Recoverable estimates (`docs/PROTOCOL.md` §1.1): each vehicle in memory
//! publishes its estimate batches with a sequence number under a source id
//! of its own, each worker keeps its last [`CACHE_BATCHES`] batches, and
//! one queryable per service answers the recovery queries of zenoh-ext
//! advanced subscribers from those caches.
//!
//! This speaks the wire convention of zenoh-ext 1.10's `AdvancedPublisher`
//! (a `SourceInfo` of source id and sequence number on every put; a
//! queryable on `{key}/@adv/pub/{zid}/{eid}/_` that answers `?_sn=a..b`)
//! without declaring an advanced publisher per vehicle: that would add a
//! cache queryable per vehicle, and every new key expression costs the
//! router time in proportion to the vehicles it knows
//! (`docs/PERFORMANCE.md`, service load benchmark). Here a vehicle costs
//! nothing more than before; the source ids are made up, one per admission
//! of a vehicle, with the session's Zenoh id.
//!
//! Only gap recovery is offered: an advanced subscriber that sees the
//! sequence of a vehicle jump asks for the missing batches. History
//! queries (late joiners) are not answered; the state query gives a
//! vehicle's latest estimate.

use std::cell::Cell;
use std::collections::VecDeque;

use sideslip_proto::{Keys, VehicleId};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::config::ZenohId;
use zenoh::query::Query;
use zenoh::sample::SourceInfo;
use zenoh::session::EntityGlobalId;
use zenoh::Wait;

/// Estimate batches each worker keeps for recovery, over all its vehicles:
/// enough for the batches in flight when a link fails (the service stops
/// estimating once no samples arrive). At 100 estimates a batch (≈ 9 KB)
/// that is at most ≈ 36 MB per worker.
pub const CACHE_BATCHES: usize = 4096;

/// Set in every made-up entity id, so that none equals the id of an
/// entity the session declared (those count up from zero).
const SOURCE_BIT: u32 = 1 << 31;

/// The made-up entity ids of one worker: worker `index` of `workers`
/// hands out `index`, `index + workers`, … (with [`SOURCE_BIT`] set), so
/// the owner of an id is `(id − SOURCE_BIT) mod workers`.
pub struct SourceIds {
    next: u32,
    step: u32,
}

impl SourceIds {
    /// The ids of worker `index` of `workers`.
    pub fn new(index: usize, workers: usize) -> Self {
        Self {
            next: index as u32,
            step: workers.max(1) as u32,
        }
    }

    /// A fresh id. They repeat only after 2³¹ / workers admissions.
    pub fn next_id(&mut self) -> u32 {
        let id = SOURCE_BIT | (self.next & !SOURCE_BIT);
        self.next = self.next.wrapping_add(self.step) & !SOURCE_BIT;
        id
    }
}

/// The worker that owns made-up entity id `eid`, if it is one.
pub fn owner(eid: u32, workers: usize) -> Option<usize> {
    (eid & SOURCE_BIT != 0).then(|| (eid & !SOURCE_BIT) as usize % workers.max(1))
}

/// One vehicle's estimates source: its entity id and the sequence number
/// of its next batch.
pub struct Sequence {
    eid: u32,
    next: Cell<u32>,
}

impl Sequence {
    /// A source with entity id `eid`, starting at sequence number 0.
    pub fn new(eid: u32) -> Self {
        Self {
            eid,
            next: Cell::new(0),
        }
    }

    /// The entity id.
    pub fn eid(&self) -> u32 {
        self.eid
    }

    /// Takes the next sequence number.
    pub fn take(&self) -> u32 {
        let sn = self.next.get();
        self.next.set(sn.wrapping_add(1));
        sn
    }
}

/// The `SourceInfo` of batch `sn` of source `eid` in the session `zid`.
pub fn source_info(zid: ZenohId, eid: u32, sn: u32) -> SourceInfo {
    SourceInfo::new(EntityGlobalId::new(zid, eid), sn)
}

/// One cached estimate batch.
struct Cached {
    eid: u32,
    sn: u32,
    id: VehicleId,
    payload: ZBytes,
    encoding: Encoding,
}

/// A worker's last [`CACHE_BATCHES`] estimate batches.
pub struct Cache {
    batches: VecDeque<Cached>,
    capacity: usize,
}

impl Cache {
    /// An empty cache of `capacity` batches.
    pub fn new(capacity: usize) -> Self {
        Self {
            batches: VecDeque::with_capacity(capacity.min(CACHE_BATCHES)),
            capacity: capacity.max(1),
        }
    }

    /// Keeps batch `sn` of source `eid` (vehicle `id`), dropping the oldest
    /// when full.
    pub fn keep(&mut self, eid: u32, sn: u32, id: &VehicleId, payload: ZBytes, encoding: Encoding) {
        if self.batches.len() >= self.capacity {
            self.batches.pop_front();
        }
        self.batches.push_back(Cached {
            eid,
            sn,
            id: id.clone(),
            payload,
            encoding,
        });
    }

    /// Replies to `query` with the cached batches `request` asks for, in
    /// order, each on its vehicle's estimates key with its `SourceInfo`;
    /// how many.
    pub fn answer(&self, request: &Request, query: &Query, keys: &Keys, zid: ZenohId) -> usize {
        let matching: Vec<&Cached> = self
            .batches
            .iter()
            .filter(|b| b.eid == request.eid && request.contains(b.sn))
            .collect();
        let skip = request.max.map_or(0, |max| matching.len().saturating_sub(max));
        let mut sent = 0;
        for batch in &matching[skip..] {
            let key = keys.estimates(&batch.id);
            match query
                .reply(key.clone(), batch.payload.clone())
                .encoding(batch.encoding.clone())
                .source_info(source_info(zid, batch.eid, batch.sn))
                .wait()
            {
                Ok(()) => sent += 1,
                Err(e) => tracing::warn!("cannot resend estimates {} of {key}: {e}", batch.sn),
            }
        }
        sent
    }
}

/// A recovery query of an advanced subscriber: whose batches, and which.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    /// The made-up entity id of the vehicle's source.
    pub eid: u32,
    /// The first sequence number asked for (`None`: from the oldest).
    pub first: Option<u32>,
    /// The last one (`None`: to the newest).
    pub last: Option<u32>,
    /// At most this many, the newest (`_max`).
    pub max: Option<usize>,
}

impl Request {
    /// The request of a query on `key` (`…/@adv/{entity}/{zid}/{eid}/…`)
    /// with parameters `sn` (`_sn`: `a..b`, `a..`, `..b` or `a`) and `max`
    /// (`_max`); `None` if the key names no entity id (a history query).
    pub fn parse(key: &str, sn: Option<&str>, max: Option<&str>) -> Option<Request> {
        let mut chunks = key.split('/').skip_while(|c| *c != "@adv");
        let eid = chunks.nth(3)?.parse::<u32>().ok()?;
        let bound = |s: &str| s.parse::<u32>().ok();
        let (first, last) = match sn {
            None => (None, None),
            Some(range) => match range.split_once("..") {
                Some((a, b)) => (bound(a), bound(b)),
                None => (bound(range), bound(range)),
            },
        };
        Some(Request {
            eid,
            first,
            last,
            max: max.and_then(|m| m.parse().ok()),
        })
    }

    /// Whether sequence number `sn` is asked for.
    pub fn contains(&self, sn: u32) -> bool {
        self.first.is_none_or(|a| sn >= a) && self.last.is_none_or(|b| sn <= b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_ids_are_distinct_flagged_and_name_their_worker() {
        let mut ids: Vec<u32> = Vec::new();
        for index in 0..3 {
            let mut source = SourceIds::new(index, 3);
            for _ in 0..100 {
                let id = source.next_id();
                assert_ne!(id & SOURCE_BIT, 0);
                assert_eq!(owner(id, 3), Some(index));
                ids.push(id);
            }
        }
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), 300);
        assert_eq!(owner(7, 3), None, "a declared entity's id is not ours");
    }

    #[test]
    fn requests_parse_the_advanced_subscribers_queries() {
        let key = "sideslip/v1/vehicles/car-1/estimates/@adv/*/0123abcd/2147483650/**";
        let r = Request::parse(key, Some("5.."), None).expect("a recovery query");
        assert_eq!(r.eid, 2_147_483_650);
        assert!(!r.contains(4) && r.contains(5) && r.contains(u32::MAX));
        let r = Request::parse(key, Some("5..7"), Some("2")).expect("bounded");
        assert!(r.contains(7) && !r.contains(8));
        assert_eq!(r.max, Some(2));
        let r = Request::parse(key, Some("9"), None).expect("one");
        assert!(r.contains(9) && !r.contains(10) && !r.contains(8));
        assert_eq!(
            Request::parse("sideslip/v1/vehicles/*/estimates/@adv/**", None, Some("1")),
            None,
            "a history query names no source"
        );
    }

    #[test]
    fn sequences_count_up_from_zero() {
        let s = Sequence::new(SOURCE_BIT | 4);
        assert_eq!((s.take(), s.take(), s.take()), (0, 1, 2));
        assert_eq!(s.eid(), SOURCE_BIT | 4);
    }
}
