//! The partition hash of a vehicle id, and fleets split by it.
//!
//! The hash is FNV-1a 64 over the id's bytes (offset basis
//! `0xcbf29ce484222325`, prime `0x100000001b3`): the same in every process,
//! build and language, unlike std's randomly seeded `RandomState`. The
//! service routes a vehicle to worker `fnv1a64(id) mod workers`; a batch
//! run's `--partition i/N` keeps the vehicles with `fnv1a64(id) mod N = i`,
//! so N machines share a fleet with no coordination, and orders its output
//! by it (vehicles in ascending hash, then id), so each partition's output is
//! a subsequence of the output of one run over the whole fleet.

use std::fmt;
use std::str::FromStr;

/// FNV-1a, 64 bits, of `bytes`: the partition hash of a vehicle id.
///
/// ```
/// use sideslip_proto::partition::fnv1a64;
/// assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
/// assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
/// ```
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    bytes
        .iter()
        .fold(OFFSET, |hash, &b| (hash ^ u64::from(b)).wrapping_mul(PRIME))
}

/// One of `count` partitions of a fleet: `index/count`, `0 ≤ index < count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Partition {
    /// This partition, from 0.
    pub index: u64,
    /// The number of partitions, at least 1.
    pub count: u64,
}

impl Partition {
    /// Whether the vehicle with id hash `hash` belongs to this partition.
    pub fn contains(&self, hash: u64) -> bool {
        hash % self.count == self.index
    }

    /// Whether this is the first partition: rows that belong to no vehicle
    /// (an id that cannot be read) are reported by it alone, so that the N
    /// partitions together count every row once.
    pub fn is_first(&self) -> bool {
        self.index == 0
    }
}

impl fmt::Display for Partition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Partition {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let usage = || format!("`{s}` is not a partition: give i/N with 0 ≤ i < N, e.g. 0/4");
        let (index, count) = s.split_once('/').ok_or_else(usage)?;
        let index: u64 = index.trim().parse().map_err(|_| usage())?;
        let count: u64 = count.trim().parse().map_err(|_| usage())?;
        if count == 0 || index >= count {
            return Err(usage());
        }
        Ok(Partition { index, count })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a64_matches_the_reference_vectors() {
        // From the FNV reference test suite.
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn partitions_parse_and_split_the_fleet_once() {
        assert_eq!(
            "2/5".parse::<Partition>().unwrap(),
            Partition { index: 2, count: 5 }
        );
        for bad in ["5/5", "1/0", "1", "a/3", "-1/3", ""] {
            assert!(bad.parse::<Partition>().is_err(), "{bad}");
        }
        let parts: Vec<Partition> = (0..3).map(|index| Partition { index, count: 3 }).collect();
        let mut sizes = [0; 3];
        for k in 0..300 {
            let hash = fnv1a64(format!("sim-{k:04}").as_bytes());
            let owners: Vec<usize> = (0..3).filter(|&p| parts[p].contains(hash)).collect();
            assert_eq!(owners.len(), 1);
            sizes[owners[0]] += 1;
        }
        assert!(sizes.iter().all(|&n| n > 50), "{sizes:?}");
    }
}
