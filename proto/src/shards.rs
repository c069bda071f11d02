//! Shards: the fixed split of a fleet that the shard keys carry
//! (`docs/PROTOCOL.md` §15). A vehicle belongs to shard
//! `fnv1a64(vehicle_id) mod S`, with the shard count S fixed per deployment
//! ([`DEFAULT_SHARD_COUNT`]); gateways put the samples of a shard's vehicles
//! together on `{prefix}/v1/shards/{s}/samples`, and an instance serves a
//! [`ShardSet`] of them.
//!
//! ```
//! use sideslip_proto::shards::{shard_of, ShardSet, DEFAULT_SHARD_COUNT};
//! let s = shard_of("car-42", DEFAULT_SHARD_COUNT);
//! assert!(s < DEFAULT_SHARD_COUNT);
//! let first_half = ShardSet::parse("0/2", 256).unwrap();
//! assert_eq!(first_half.to_string(), "0-127");
//! assert_eq!(first_half.contains(s), s < 128);
//! ```

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::partition::fnv1a64;

/// The shard count of a deployment that does not set one.
pub const DEFAULT_SHARD_COUNT: u32 = 256;

/// The largest shard count accepted (a shard is one Zenoh key per
/// channel; more than this many is not a shard but a vehicle).
pub const MAX_SHARD_COUNT: u32 = 65_536;

/// The shard of `vehicle_id` among `count` shards:
/// `fnv1a64(vehicle_id) mod count` (a `count` of 0 is taken as 1).
///
/// ```
/// use sideslip_proto::shards::shard_of;
/// // The same in every process, build and language.
/// assert_eq!(shard_of("car-1", 256), shard_of("car-1", 256));
/// assert_eq!(shard_of("anything", 1), 0);
/// ```
pub fn shard_of(vehicle_id: &str, count: u32) -> u32 {
    (fnv1a64(vehicle_id.as_bytes()) % u64::from(count.max(1))) as u32
}

/// An inclusive range of shards, `first..=last`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ShardRange {
    /// The first shard of the range.
    pub first: u32,
    /// The last shard of the range (inclusive).
    pub last: u32,
}

impl fmt::Display for ShardRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.first == self.last {
            write!(f, "{}", self.first)
        } else {
            write!(f, "{}-{}", self.first, self.last)
        }
    }
}

/// Why a shard set or count was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ShardSetError {
    /// The shard count is 0 or above [`MAX_SHARD_COUNT`].
    BadCount {
        /// The count given.
        count: u32,
    },
    /// A part of the text is not `all`, `A`, `A-B` or `i/N`.
    Syntax {
        /// The whole text.
        text: String,
        /// The part that did not parse.
        part: String,
    },
    /// A shard is not below the shard count.
    OutOfRange {
        /// The whole text.
        text: String,
        /// The offending shard.
        shard: u32,
        /// The shard count.
        count: u32,
    },
    /// `i/N` with `N` = 0, `i ≥ N` or `N` above the shard count.
    BadBlock {
        /// The whole text.
        text: String,
        /// The part.
        part: String,
        /// The shard count.
        count: u32,
    },
    /// The set is empty (e.g. `5-3`).
    Empty {
        /// The whole text.
        text: String,
    },
}

impl fmt::Display for ShardSetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const FORMS: &str =
            "give `all`, a shard `A`, a range `A-B` or the i-th of N blocks `i/N`, several joined by ','";
        match self {
            ShardSetError::BadCount { count } => write!(
                f,
                "shard count {count} is out of range: it must be 1 to {MAX_SHARD_COUNT} (default {DEFAULT_SHARD_COUNT}), and the same in every instance and gateway of a deployment"
            ),
            ShardSetError::Syntax { text, part } => write!(f, "shard set `{text}`: cannot read `{part}`: {FORMS}"),
            ShardSetError::OutOfRange { text, shard, count } => write!(
                f,
                "shard set `{text}`: shard {shard} is not below the shard count {count}: shards are numbered 0 to {}",
                count - 1
            ),
            ShardSetError::BadBlock { text, part, count } => write!(
                f,
                "shard set `{text}`: `{part}` needs 0 ≤ i < N ≤ {count} (the shard count)"
            ),
            ShardSetError::Empty { text } => write!(f, "shard set `{text}` is empty: {FORMS}"),
        }
    }
}

impl std::error::Error for ShardSetError {}

/// A set of shards out of `count`, as sorted, merged, inclusive ranges:
/// what one service instance serves.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShardSet {
    count: u32,
    ranges: Vec<ShardRange>,
}

impl ShardSet {
    /// Every shard of `count`.
    pub fn all(count: u32) -> Result<Self, ShardSetError> {
        check_count(count)?;
        Ok(Self {
            count,
            ranges: vec![ShardRange {
                first: 0,
                last: count - 1,
            }],
        })
    }

    /// Parses `all`, `A`, `A-B` (inclusive) or `i/N` (the i-th of N
    /// contiguous near-equal blocks, shards `i·count/N .. (i+1)·count/N`),
    /// several joined by `,`.
    ///
    /// ```
    /// use sideslip_proto::shards::ShardSet;
    /// assert_eq!(ShardSet::parse("all", 8).unwrap().to_string(), "0-7");
    /// assert_eq!(ShardSet::parse("1/3", 8).unwrap().to_string(), "2-4");
    /// assert_eq!(ShardSet::parse("6,0-2,3", 8).unwrap().to_string(), "0-3,6");
    /// assert!(ShardSet::parse("8", 8).is_err());
    /// ```
    pub fn parse(text: &str, count: u32) -> Result<Self, ShardSetError> {
        check_count(count)?;
        let mut ranges = Vec::new();
        for part in text.split(',').map(str::trim) {
            ranges.push(parse_part(text, part, count)?);
        }
        Self::from_ranges(text, count, ranges)
    }

    fn from_ranges(text: &str, count: u32, mut ranges: Vec<ShardRange>) -> Result<Self, ShardSetError> {
        ranges.retain(|r| r.first <= r.last);
        ranges.sort();
        let mut merged: Vec<ShardRange> = Vec::with_capacity(ranges.len());
        for range in ranges {
            match merged.last_mut() {
                Some(last) if range.first <= last.last.saturating_add(1) => {
                    last.last = last.last.max(range.last)
                }
                _ => merged.push(range),
            }
        }
        if merged.is_empty() {
            return Err(ShardSetError::Empty {
                text: text.to_owned(),
            });
        }
        Ok(Self {
            count,
            ranges: merged,
        })
    }

    /// The shard count S the set is out of.
    pub fn count(&self) -> u32 {
        self.count
    }

    /// Whether shard `s` is in the set.
    pub fn contains(&self, s: u32) -> bool {
        self.ranges.iter().any(|r| r.first <= s && s <= r.last)
    }

    /// Whether the vehicle `vehicle_id` hashes to a shard of the set
    /// ([`shard_of`] with the set's count): an instance serving the set owns
    /// that vehicle on either path, its shard keys and its per-vehicle keys
    /// (docs/PROTOCOL.md §15.1), so two instances of one deployment never
    /// both keep a filter for one vehicle.
    ///
    /// ```
    /// use sideslip_proto::shards::{shard_of, ShardSet};
    /// let all = ShardSet::all(256).unwrap();
    /// assert!(all.contains_vehicle("car-1"));
    /// let own = shard_of("car-1", 256);
    /// let one = ShardSet::parse(&own.to_string(), 256).unwrap();
    /// assert!(one.contains_vehicle("car-1"));
    /// ```
    pub fn contains_vehicle(&self, vehicle_id: &str) -> bool {
        self.is_all() || self.contains(shard_of(vehicle_id, self.count))
    }

    /// Whether the set is every shard.
    pub fn is_all(&self) -> bool {
        self.len() == self.count as usize
    }

    /// The number of shards in the set.
    pub fn len(&self) -> usize {
        self.ranges.iter().map(|r| (r.last - r.first) as usize + 1).sum()
    }

    /// Always false: a shard set has at least one shard.
    pub fn is_empty(&self) -> bool {
        self.ranges.is_empty()
    }

    /// The sorted, merged ranges.
    pub fn ranges(&self) -> &[ShardRange] {
        &self.ranges
    }

    /// The shards in ascending order.
    pub fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        self.ranges.iter().flat_map(|r| r.first..=r.last)
    }
}

impl fmt::Display for ShardSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, range) in self.ranges.iter().enumerate() {
            if i > 0 {
                f.write_str(",")?;
            }
            write!(f, "{range}")?;
        }
        Ok(())
    }
}

fn check_count(count: u32) -> Result<(), ShardSetError> {
    if count == 0 || count > MAX_SHARD_COUNT {
        return Err(ShardSetError::BadCount { count });
    }
    Ok(())
}

fn parse_part(text: &str, part: &str, count: u32) -> Result<ShardRange, ShardSetError> {
    let syntax = || ShardSetError::Syntax {
        text: text.to_owned(),
        part: part.to_owned(),
    };
    let number = |s: &str| -> Result<u32, ShardSetError> {
        if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
            return Err(syntax());
        }
        s.parse().map_err(|_| syntax())
    };
    let in_range = |shard: u32| -> Result<u32, ShardSetError> {
        if shard < count {
            Ok(shard)
        } else {
            Err(ShardSetError::OutOfRange {
                text: text.to_owned(),
                shard,
                count,
            })
        }
    };
    if part == "all" {
        return Ok(ShardRange {
            first: 0,
            last: count - 1,
        });
    }
    if let Some((i, n)) = part.split_once('/') {
        let (i, n) = (number(i)?, number(n)?);
        if n == 0 || i >= n || n > count {
            return Err(ShardSetError::BadBlock {
                text: text.to_owned(),
                part: part.to_owned(),
                count,
            });
        }
        let start = |k: u32| (u64::from(k) * u64::from(count) / u64::from(n)) as u32;
        return Ok(ShardRange {
            first: start(i),
            last: start(i + 1) - 1,
        });
    }
    if let Some((a, b)) = part.split_once('-') {
        return Ok(ShardRange {
            first: in_range(number(a)?)?,
            last: in_range(number(b)?)?,
        });
    }
    let shard = in_range(number(part)?)?;
    Ok(ShardRange {
        first: shard,
        last: shard,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_of_n_cover_every_shard_once() {
        for count in [1, 7, 256, 1000] {
            for n in 1..=count.min(9) {
                let mut seen = vec![0u32; count as usize];
                for i in 0..n {
                    let set = ShardSet::parse(&format!("{i}/{n}"), count).unwrap();
                    for s in set.iter() {
                        seen[s as usize] += 1;
                    }
                }
                assert!(seen.iter().all(|&k| k == 1), "count {count}, n {n}: {seen:?}");
            }
        }
    }

    #[test]
    fn ranges_merge_and_display_round_trips() {
        let set = ShardSet::parse("10-12, 3, 4-9,200", 256).unwrap();
        assert_eq!(set.to_string(), "3-12,200");
        assert_eq!(set.len(), 11);
        assert_eq!(ShardSet::parse(&set.to_string(), 256).unwrap(), set);
        assert!(!set.is_all());
        assert!(ShardSet::parse("0-255", 256).unwrap().is_all());
    }

    #[test]
    fn bad_sets_say_why() {
        let err = |t: &str| ShardSet::parse(t, 16).unwrap_err().to_string();
        assert!(err("16").contains("not below the shard count 16"));
        assert!(err("x").contains("cannot read `x`"));
        assert!(err("3/2").contains("0 ≤ i < N"));
        assert!(err("-1").contains("cannot read"));
        assert!(err("5-3").contains("is empty"));
        assert!(ShardSet::all(0).unwrap_err().to_string().contains("1 to 65536"));
    }

    #[test]
    fn shard_of_is_the_partition_hash() {
        assert_eq!(shard_of("a", 256), (0xaf63_dc4c_8601_ec8c_u64 % 256) as u32);
        assert_eq!(shard_of("a", 0), 0);
    }
}
