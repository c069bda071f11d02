//! Live streams of what the service publishes: a [`Subscription`] receives
//! the messages of one per-vehicle channel (`estimates` or `events`) for one
//! vehicle or all of them, decoded, with the vehicle id taken from the key.
//! For estimates it is a zenoh-ext advanced subscriber: estimate batches
//! lost on the way are recovered from the service's cache, in order, and
//! those that could not be are counted ([`Subscription::missed`]). Events
//! carry no sequence numbers, and for them it is a plain subscriber: an
//! advanced one orders unsequenced samples by their router timestamps and
//! drops any older than the last one delivered from the same router, which
//! events sent by different service workers often are.

use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use sideslip_proto::codec::Limits;
use sideslip_proto::keys::{Channel, KeyTarget, Keys};
use sideslip_proto::{Message, VehicleId};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh_ext::AdvancedSubscriber;

use crate::error::{Error, Result};

/// Limits for messages the service sends: they are already in memory and
/// come from the service, whose own batch limit may be configured above the
/// protocol's default, so the client does not cap them.
pub(crate) const RECEIVE_LIMITS: Limits = Limits {
    max_payload: usize::MAX,
    max_batch: usize::MAX,
};

/// A subscription to one channel of one vehicle or of all vehicles, made by
/// [`crate::Client::subscribe_estimates`] or
/// [`crate::Client::subscribe_events`].
///
/// Messages are queued by Zenoh (up to [`Subscription::CAPACITY`]) until
/// [`Subscription::recv`] takes them; a consumer that falls behind slows the
/// delivery rather than losing messages. Dropping the subscription
/// undeclares it.
pub struct Subscription<T> {
    subscriber: Inner,
    missed: Arc<AtomicU64>,
    keys: Keys,
    channel: Channel,
    message: PhantomData<fn() -> T>,
}

impl<T: Message> Subscription<T> {
    /// Messages queued before [`Subscription::recv`] takes them.
    pub const CAPACITY: usize = 4096;

    /// A subscription of a sequenced channel (estimates), counting what
    /// could not be recovered.
    pub(crate) async fn sequenced(
        subscriber: AdvancedSubscriber<FifoChannelHandler<Sample>>,
        keys: Keys,
        channel: Channel,
    ) -> zenoh::Result<Self> {
        let missed = Arc::new(AtomicU64::new(0));
        let count = Arc::clone(&missed);
        subscriber
            .sample_miss_listener()
            .callback(move |miss| {
                count.fetch_add(u64::from(miss.nb()), Ordering::Relaxed);
            })
            .background()
            .await?;
        Ok(Self {
            subscriber: Inner::Advanced(subscriber),
            missed,
            keys,
            channel,
            message: PhantomData,
        })
    }

    /// A subscription of an unsequenced channel (events).
    pub(crate) fn plain(
        subscriber: Subscriber<FifoChannelHandler<Sample>>,
        keys: Keys,
        channel: Channel,
    ) -> Self {
        Self {
            subscriber: Inner::Plain(subscriber),
            missed: Arc::new(AtomicU64::new(0)),
            keys,
            channel,
            message: PhantomData,
        }
    }

    /// Messages of a sequenced publisher (the service's estimates) that
    /// were lost on the way and could not be recovered, since subscribing.
    pub fn missed(&self) -> u64 {
        self.missed.load(Ordering::Relaxed)
    }

    /// The next message and the vehicle it is about; `None` once the
    /// subscription or the session is closed.
    ///
    /// A message that cannot be decoded, or that arrives on a key that is
    /// not a valid vehicle key, is returned as an `Err`; the subscription
    /// stays usable (skip it and call `recv` again).
    pub async fn recv(&self) -> Option<Result<(VehicleId, T)>> {
        loop {
            let sample = self.subscriber.handler().recv_async().await.ok()?;
            if sample.kind() == SampleKind::Put {
                return Some(decode_sample(&self.keys, self.channel, &sample));
            }
        }
    }

    /// A message if one is queued now, without waiting.
    pub fn try_recv(&self) -> Option<Result<(VehicleId, T)>> {
        loop {
            let sample = self.subscriber.handler().try_recv().ok().flatten()?;
            if sample.kind() == SampleKind::Put {
                return Some(decode_sample(&self.keys, self.channel, &sample));
            }
        }
    }

    /// The key expression subscribed to.
    pub fn key_expr(&self) -> &str {
        self.subscriber.key_expr()
    }
}

/// The Zenoh subscriber behind a [`Subscription`].
enum Inner {
    /// With recovery, for sequenced channels.
    Advanced(AdvancedSubscriber<FifoChannelHandler<Sample>>),
    /// Without, for unsequenced ones.
    Plain(Subscriber<FifoChannelHandler<Sample>>),
}

impl Inner {
    fn handler(&self) -> &FifoChannelHandler<Sample> {
        match self {
            Inner::Advanced(s) => s,
            Inner::Plain(s) => s,
        }
    }

    fn key_expr(&self) -> &str {
        match self {
            Inner::Advanced(s) => s.key_expr().as_str(),
            Inner::Plain(s) => s.key_expr().as_str(),
        }
    }
}

/// The vehicle id of a key on `channel` under `keys`' prefix.
pub(crate) fn vehicle_of(keys: &Keys, channel: Channel, key: &str) -> Result<VehicleId> {
    match keys.parse(key) {
        Ok(KeyTarget::Vehicle { id, channel: found }) if found == channel => Ok(id),
        Ok(_) => Err(Error::UnexpectedKey {
            key: key.to_owned(),
            detail: format!("expected a vehicle's `{channel}` key"),
        }),
        Err(e) => Err(Error::UnexpectedKey {
            key: key.to_owned(),
            detail: e.to_string(),
        }),
    }
}

fn decode_sample<T: Message>(keys: &Keys, channel: Channel, sample: &Sample) -> Result<(VehicleId, T)> {
    let key = sample.key_expr().as_str();
    let id = vehicle_of(keys, channel, key)?;
    let bytes = sample.payload().to_bytes();
    let message = RECEIVE_LIMITS
        .decode::<T>(&bytes, &sample.encoding().to_string())
        .map_err(|source| Error::Decode {
            key: key.to_owned(),
            source,
        })?;
    Ok((id, message))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vehicle_of_accepts_the_channel_and_rejects_others() {
        let keys = Keys::default();
        let id =
            vehicle_of(&keys, Channel::Estimates, "sideslip/v1/vehicles/car-1/estimates").expect("valid");
        assert_eq!(id.as_str(), "car-1");
        let err = vehicle_of(&keys, Channel::Estimates, "sideslip/v1/vehicles/car-1/events").unwrap_err();
        assert!(err.to_string().contains("`estimates`"), "{err}");
        let err = vehicle_of(&keys, Channel::Events, "other/v1/vehicles/car-1/events").unwrap_err();
        assert!(matches!(err, Error::UnexpectedKey { .. }), "{err}");
        let err = vehicle_of(&keys, Channel::Events, "sideslip/v1/vehicles/car@1/events").unwrap_err();
        assert!(err.to_string().contains("'@'"), "{err}");
    }
}
