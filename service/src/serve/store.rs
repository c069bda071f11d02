//! Durable filter state: one redb database, one table `vehicles` keyed by
//! vehicle id, each value the postcard of a [`Vehicle`] (its tracker, which
//! carries the vehicle's config, its counters and latest estimate) behind a
//! record-format number.
//!
//! Workers write all their changed vehicles in **one write transaction per
//! checkpoint period** (and at eviction and shutdown), committed with
//! `Durability::Immediate`: when `commit` returns the data is on disk, and
//! redb's copy-on-write commit is atomic, so a `kill -9` or power loss
//! leaves the last committed checkpoint intact and loses at most one period
//! of filter evolution.

use std::fmt;
use std::path::{Path, PathBuf};

use redb::{Database, Durability, ReadableDatabase, ReadableTable, TableDefinition};

use super::vehicle::Vehicle;

/// The table of vehicle records.
const VEHICLES: TableDefinition<&str, &[u8]> = TableDefinition::new("vehicles");

/// The record format written by this build (the first byte of a record).
/// Format 2: the vehicle parameters carry the tyre law, friction and roll
/// gradient (SPEC §1.4–1.5); a format-1 record is reported, not misread.
pub const RECORD_FORMAT: u8 = 2;

/// A database failure, with the file and what to do.
#[derive(Debug)]
pub struct StoreError {
    path: PathBuf,
    detail: String,
}

impl fmt::Display for StoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "checkpoint database {}: {}", self.path.display(), self.detail)
    }
}

impl std::error::Error for StoreError {}

/// The checkpoint database.
#[derive(Debug)]
pub struct Store {
    db: Database,
    path: PathBuf,
}

impl Store {
    /// Opens (or creates) the database at `path` and its table.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let fail = |detail: String| StoreError {
            path: path.to_owned(),
            detail,
        };
        let db = Database::create(path).map_err(|e| match e {
            redb::DatabaseError::DatabaseAlreadyOpen => fail(
                "already open by another process; stop the other sideslip or give another --db".to_owned(),
            ),
            other => fail(format!("cannot open it: {other}")),
        })?;
        let store = Self {
            db,
            path: path.to_owned(),
        };
        store.write(|table| {
            let _ = table;
            Ok(())
        })?;
        Ok(store)
    }

    fn error(&self, e: impl fmt::Display) -> StoreError {
        StoreError {
            path: self.path.clone(),
            detail: e.to_string(),
        }
    }

    fn write(
        &self,
        body: impl FnOnce(&mut redb::Table<'_, &str, &[u8]>) -> Result<(), redb::Error>,
    ) -> Result<(), StoreError> {
        let run = || -> Result<(), redb::Error> {
            let mut txn = self.db.begin_write()?;
            txn.set_durability(Durability::Immediate)?;
            {
                let mut table = txn.open_table(VEHICLES)?;
                body(&mut table)?;
            }
            txn.commit()?;
            Ok(())
        };
        run().map_err(|e| self.error(e))
    }

    /// Every stored vehicle id.
    pub fn vehicle_ids(&self) -> Result<Vec<String>, StoreError> {
        let run = || -> Result<Vec<String>, redb::Error> {
            let txn = self.db.begin_read()?;
            let table = txn.open_table(VEHICLES)?;
            let mut ids = Vec::new();
            for entry in table.iter()? {
                let (key, _) = entry?;
                ids.push(key.value().to_owned());
            }
            Ok(ids)
        };
        run().map_err(|e| self.error(e))
    }

    /// The stored vehicle `id`, if any. A record that cannot be decoded (a
    /// newer format, or damage) is an error naming the vehicle.
    pub fn load(&self, id: &str) -> Result<Option<Vehicle>, StoreError> {
        let run = || -> Result<Option<Vec<u8>>, redb::Error> {
            let txn = self.db.begin_read()?;
            let table = txn.open_table(VEHICLES)?;
            let bytes = table.get(id)?.map(|v| v.value().to_vec());
            Ok(bytes)
        };
        let Some(bytes) = run().map_err(|e| self.error(e))? else {
            return Ok(None);
        };
        decode_record(&bytes)
            .map(Some)
            .map_err(|detail| self.error(format!("record of vehicle `{id}` is unreadable: {detail}")))
    }

    /// Writes every `(id, vehicle)` in one durable transaction.
    pub fn save<'a>(
        &self,
        vehicles: impl IntoIterator<Item = (&'a str, &'a Vehicle)>,
    ) -> Result<usize, StoreError> {
        let mut records = Vec::new();
        for (id, vehicle) in vehicles {
            records.push((id, encode_record(vehicle).map_err(|e| self.error(e))?));
        }
        if records.is_empty() {
            return Ok(0);
        }
        self.write(|table| {
            for (id, bytes) in &records {
                table.insert(*id, bytes.as_slice())?;
            }
            Ok(())
        })?;
        Ok(records.len())
    }
}

/// The record bytes of a vehicle: the format byte, then postcard.
pub fn encode_record(vehicle: &Vehicle) -> Result<Vec<u8>, postcard::Error> {
    let mut bytes = vec![RECORD_FORMAT];
    bytes.extend(postcard::to_allocvec(vehicle)?);
    Ok(bytes)
}

/// The vehicle of record bytes.
pub fn decode_record(bytes: &[u8]) -> Result<Vehicle, String> {
    match bytes.split_first() {
        Some((&RECORD_FORMAT, body)) => postcard::from_bytes(body).map_err(|e| e.to_string()),
        Some((format, _)) => Err(format!(
            "record format {format}, this build reads format {RECORD_FORMAT}"
        )),
        None => Err("empty record".to_owned()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sideslip_estimator::TrackerConfig;

    #[test]
    fn vehicles_survive_a_reopen_bit_for_bit() {
        let dir = std::env::temp_dir().join(format!("sideslip-store-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("unit.redb");
        let _ = std::fs::remove_file(&path);
        let mut vehicle = Vehicle::new(TrackerConfig::default()).unwrap();
        let samples: Vec<_> = (0..50)
            .map(|k| sideslip_proto::Sample {
                t_us: k * 10_000,
                steer: 0.3,
                ax: 0.1,
                yaw_rate: Some(0.05),
                ay: Some(1.0),
                speed: Some(20.0),
            })
            .collect();
        vehicle.process(&samples[..25]);
        {
            let store = Store::open(&path).unwrap();
            assert_eq!(store.save([("car-1", &vehicle)]).unwrap(), 1);
        }
        let store = Store::open(&path).unwrap();
        assert_eq!(store.vehicle_ids().unwrap(), ["car-1"]);
        let mut restored = store.load("car-1").unwrap().unwrap();
        // Scratch buffers are not state: compare what is stored.
        assert_eq!(
            encode_record(&restored).unwrap(),
            encode_record(&vehicle).unwrap()
        );
        assert_eq!(
            restored.process(&samples[25..]).estimates,
            vehicle.process(&samples[25..]).estimates
        );
        assert!(store.load("car-2").unwrap().is_none());
        drop(store);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_record_of_another_format_is_refused() {
        assert!(decode_record(&[9, 1, 2]).unwrap_err().contains("format 9"));
        assert!(decode_record(&[]).is_err());
    }
}
