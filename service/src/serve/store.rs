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
//!
//! A second table, `pending`, holds the sample batches still queued when a
//! shutdown's `drain_timeout` ran out ([`PendingBatch`]); the next start
//! takes them out and processes them before any new input.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{PoisonError, RwLock};

use redb::{Database, Durability, ReadableDatabase, ReadableTable, TableDefinition};

use super::vehicle::Vehicle;

/// The table of vehicle records.
const VEHICLES: TableDefinition<&str, &[u8]> = TableDefinition::new("vehicles");

/// The table of sample batches left queued at shutdown, in queue order.
const PENDING: TableDefinition<u64, &[u8]> = TableDefinition::new("pending");

/// A sample batch taken off a worker queue after the drain deadline of a
/// shutdown: stored, not processed, and processed first at the next start.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PendingBatch {
    /// The vehicle.
    pub vehicle_id: String,
    /// The shard key it came in on; `None`: the vehicle's own key.
    pub shard: Option<u32>,
    /// Whether it came in JSON (else postcard).
    pub json: bool,
    /// Its samples.
    pub samples: Vec<sideslip_proto::Sample>,
}

/// The record format written by this build (the first byte of a record).
/// Format 2: the vehicle parameters carry the tyre law, friction and roll
/// gradient (SPEC §1.4–1.5). Format 3: they carry the augmentation, the
/// filter config the stiffness scale's noise, and the tracker's filter may
/// be the augmented one (SPEC §1.6). Format 4: the same fields, but an
/// adaptation window's innovations, residuals and weights are empty unless
/// its adaptation reads them (a build that reads format 3 would index the
/// empty ones, so it is told the format instead). An older record is
/// reported, not misread; format 3 is read as it is (the window is trimmed
/// when decoded).
pub const RECORD_FORMAT: u8 = 4;

/// Older record formats this build reads: their postcard layout is this
/// build's.
const READABLE_FORMATS: [u8; 1] = [3];

/// The checkpoint database's page cache, bytes. redb's default is 1 GiB,
/// which would grow the service by one cached page per vehicle written
/// until it reached that, beyond any memory limit sized by vehicles; with
/// the vehicles in memory and their records already in hand, the cache
/// only speeds up restores (docs/PERFORMANCE.md, "Memory per vehicle").
pub const CACHE_BYTES: usize = 16 * 1024 * 1024;

/// A checkpoint-database failure: which file, what the service was doing,
/// and the underlying redb or codec error as [`std::error::Error::source`].
#[derive(Debug)]
pub enum StoreError {
    /// Another process (or another server in this one) holds the database.
    AlreadyOpen {
        /// The database file.
        path: PathBuf,
    },
    /// The file could not be opened or created as a redb database.
    Open {
        /// The database file.
        path: PathBuf,
        /// What redb said.
        source: redb::DatabaseError,
    },
    /// A read or write transaction failed (disk full, I/O error, damage).
    Transaction {
        /// The database file.
        path: PathBuf,
        /// What the service was doing, e.g. `"writing a checkpoint"`.
        action: &'static str,
        /// What redb said.
        source: redb::Error,
    },
    /// A vehicle could not be encoded as a record (does not happen for a
    /// vehicle the service built).
    Encode {
        /// The database file.
        path: PathBuf,
        /// The vehicle.
        vehicle: String,
        /// What postcard said.
        source: postcard::Error,
    },
    /// A stored record could not be decoded.
    Record {
        /// The database file.
        path: PathBuf,
        /// The vehicle whose record it is.
        vehicle: String,
        /// Why it cannot be read.
        source: RecordError,
    },
}

impl fmt::Display for StoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StoreError::AlreadyOpen { path } => write!(
                f,
                "checkpoint database {} is already open by another process; stop the other sideslip or give another --db",
                path.display()
            ),
            StoreError::Open { path, source } => write!(
                f,
                "cannot open the checkpoint database {}: {source}; check that its directory exists and is writable, \
                 or give another --db",
                path.display()
            ),
            StoreError::Transaction { path, action, source } => write!(
                f,
                "checkpoint database {}: {action} failed: {source}; check the disk (space, permissions, errors); \
                 the filters stay in memory and the next checkpoint period retries",
                path.display()
            ),
            StoreError::Encode { path, vehicle, source } => write!(
                f,
                "checkpoint database {}: cannot encode the record of vehicle `{vehicle}`: {source}",
                path.display()
            ),
            StoreError::Record { path, vehicle, source } => write!(
                f,
                "checkpoint database {}: the record of vehicle `{vehicle}` is unreadable: {source}",
                path.display()
            ),
        }
    }
}

impl std::error::Error for StoreError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            StoreError::AlreadyOpen { .. } => None,
            StoreError::Open { source, .. } => Some(source),
            StoreError::Transaction { source, .. } => Some(source),
            StoreError::Encode { source, .. } => Some(source),
            StoreError::Record { source, .. } => Some(source),
        }
    }
}

/// Why a stored record cannot be decoded.
#[derive(Debug)]
pub enum RecordError {
    /// The record has no bytes.
    Empty,
    /// The record was written in another format (by a newer build).
    Format {
        /// The format byte found.
        found: u8,
    },
    /// The postcard body does not decode (damage, or a build whose
    /// `Vehicle` differs without a new format number).
    Decode(postcard::Error),
}

impl fmt::Display for RecordError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RecordError::Empty => f.write_str("empty record"),
            RecordError::Format { found } => write!(
                f,
                "record format {found}, this build reads format {RECORD_FORMAT}; run the build that wrote it"
            ),
            RecordError::Decode(e) => write!(f, "cannot decode it: {e}"),
        }
    }
}

impl std::error::Error for RecordError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            RecordError::Decode(e) => Some(e),
            _ => None,
        }
    }
}

/// The checkpoint database.
///
/// After an I/O error redb fails every later operation of the same handle
/// (`PreviousIo`) until the file is closed and opened again, which would
/// turn a transient fault (a full disk) into a service that never
/// checkpoints again. So an I/O failure marks the handle, and the next
/// operation reopens the file first.
#[derive(Debug)]
pub struct Store {
    db: RwLock<Option<Database>>,
    path: PathBuf,
    failed: AtomicBool,
}

/// Opens (or creates) the database file.
fn open_database(path: &Path) -> Result<Database, StoreError> {
    Database::builder()
        .set_cache_size(CACHE_BYTES)
        .create(path)
        .map_err(|source| match source {
            redb::DatabaseError::DatabaseAlreadyOpen => StoreError::AlreadyOpen {
                path: path.to_owned(),
            },
            source => StoreError::Open {
                path: path.to_owned(),
                source,
            },
        })
}

/// Whether redb has latched this error: the handle must be reopened.
fn latches(error: &redb::Error) -> bool {
    matches!(error, redb::Error::Io(_) | redb::Error::PreviousIo)
}

impl Store {
    /// Opens (or creates) the database at `path` and its table.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let store = Self {
            db: RwLock::new(Some(open_database(path)?)),
            path: path.to_owned(),
            failed: AtomicBool::new(false),
        };
        store.write(|table| {
            let _ = table;
            Ok(())
        })?;
        Ok(store)
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Closes and reopens the file after an I/O failure (unless another
    /// thread already did).
    fn reopen(&self) -> Result<(), StoreError> {
        let mut db = self.db.write().unwrap_or_else(PoisonError::into_inner);
        if !self.failed.load(Ordering::Acquire) && db.is_some() {
            return Ok(());
        }
        // redb refuses a second handle on the same file: close the old one first.
        drop(db.take());
        *db = Some(open_database(&self.path)?);
        self.failed.store(false, Ordering::Release);
        tracing::warn!(
            "checkpoint database {} reopened after an I/O error",
            self.path.display()
        );
        Ok(())
    }

    /// Runs `body` on the database, reopening it first if an earlier I/O
    /// error latched it.
    fn with_db<T>(
        &self,
        action: &'static str,
        body: impl FnOnce(&Database) -> Result<T, redb::Error>,
    ) -> Result<T, StoreError> {
        loop {
            if self.failed.load(Ordering::Acquire) {
                self.reopen()?;
            }
            let db = self.db.read().unwrap_or_else(PoisonError::into_inner);
            if let Some(database) = db.as_ref() {
                return body(database).map_err(|source| {
                    if latches(&source) {
                        self.failed.store(true, Ordering::Release);
                    }
                    StoreError::Transaction {
                        path: self.path.clone(),
                        action,
                        source,
                    }
                });
            }
            // An earlier reopen failed: try again.
            drop(db);
            self.failed.store(true, Ordering::Release);
        }
    }

    fn write(
        &self,
        body: impl FnOnce(&mut redb::Table<'_, &str, &[u8]>) -> Result<(), redb::Error>,
    ) -> Result<(), StoreError> {
        self.with_db("writing a checkpoint", |db| {
            let mut txn = db.begin_write()?;
            txn.set_durability(Durability::Immediate)?;
            {
                let mut table = txn.open_table(VEHICLES)?;
                body(&mut table)?;
            }
            txn.commit()?;
            Ok(())
        })
    }

    /// Every stored vehicle id.
    pub fn vehicle_ids(&self) -> Result<Vec<String>, StoreError> {
        self.with_db("listing the stored vehicles", |db| {
            let txn = db.begin_read()?;
            let table = txn.open_table(VEHICLES)?;
            let mut ids = Vec::new();
            for entry in table.iter()? {
                let (key, _) = entry?;
                ids.push(key.value().to_owned());
            }
            Ok(ids)
        })
    }

    /// The stored vehicle `id`, if any. A record that cannot be decoded (a
    /// newer format, or damage) is an error naming the vehicle.
    pub fn load(&self, id: &str) -> Result<Option<Vehicle>, StoreError> {
        let bytes = self.with_db("reading a checkpoint", |db| {
            let txn = db.begin_read()?;
            let table = txn.open_table(VEHICLES)?;
            let bytes = table.get(id)?.map(|v| v.value().to_vec());
            Ok(bytes)
        })?;
        let Some(bytes) = bytes else {
            return Ok(None);
        };
        decode_record(&bytes)
            .map(Some)
            .map_err(|source| StoreError::Record {
                path: self.path.clone(),
                vehicle: id.to_owned(),
                source,
            })
    }

    /// Appends `batches` to the pending table in one durable transaction.
    pub fn save_pending(&self, batches: &[PendingBatch]) -> Result<usize, StoreError> {
        if batches.is_empty() {
            return Ok(0);
        }
        let mut records = Vec::with_capacity(batches.len());
        for batch in batches {
            let bytes = postcard::to_allocvec(batch).map_err(|source| StoreError::Encode {
                path: self.path.clone(),
                vehicle: batch.vehicle_id.clone(),
                source,
            })?;
            records.push(bytes);
        }
        self.with_db("storing the batches left at shutdown", |db| {
            let mut txn = db.begin_write()?;
            txn.set_durability(Durability::Immediate)?;
            {
                let mut table = txn.open_table(PENDING)?;
                let first = table.last()?.map_or(0, |(k, _)| k.value() + 1);
                for (key, bytes) in (first..).zip(&records) {
                    table.insert(key, bytes.as_slice())?;
                }
            }
            txn.commit()?;
            Ok(())
        })?;
        Ok(records.len())
    }

    /// Takes every pending batch out of the store, in the order stored
    /// (one transaction: read and clear). A record that cannot be decoded
    /// is logged and dropped.
    pub fn take_pending(&self) -> Result<Vec<PendingBatch>, StoreError> {
        let records = self.with_db("taking the batches left at shutdown", |db| {
            let mut txn = db.begin_write()?;
            txn.set_durability(Durability::Immediate)?;
            let mut records = Vec::new();
            {
                let mut table = txn.open_table(PENDING)?;
                for entry in table.iter()? {
                    let (_, value) = entry?;
                    records.push(value.value().to_vec());
                }
                table.retain(|_, _| false)?;
            }
            txn.commit()?;
            Ok(records)
        })?;
        Ok(records
            .iter()
            .filter_map(|bytes| match postcard::from_bytes(bytes) {
                Ok(batch) => Some(batch),
                Err(e) => {
                    tracing::error!("dropping a stored pending batch that cannot be decoded: {e}");
                    None
                }
            })
            .collect())
    }

    /// Writes every `(id, vehicle)` in one durable transaction.
    pub fn save<'a>(
        &self,
        vehicles: impl IntoIterator<Item = (&'a str, &'a Vehicle)>,
    ) -> Result<usize, StoreError> {
        let mut records = Vec::new();
        for (id, vehicle) in vehicles {
            let bytes = encode_record(vehicle).map_err(|source| StoreError::Encode {
                path: self.path.clone(),
                vehicle: id.to_owned(),
                source,
            })?;
            records.push((id, bytes));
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
pub fn decode_record(bytes: &[u8]) -> Result<Vehicle, RecordError> {
    match bytes.split_first() {
        Some((&format, body)) if format == RECORD_FORMAT || READABLE_FORMATS.contains(&format) => {
            postcard::from_bytes(body).map_err(RecordError::Decode)
        }
        Some((&found, _)) => Err(RecordError::Format { found }),
        None => Err(RecordError::Empty),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::serve::vehicle::ClockPolicy;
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
        vehicle.process(&samples[..25], &ClockPolicy::unbounded());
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
            restored
                .process(&samples[25..], &ClockPolicy::unbounded())
                .estimates,
            vehicle
                .process(&samples[25..], &ClockPolicy::unbounded())
                .estimates
        );
        assert!(store.load("car-2").unwrap().is_none());
        drop(store);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A 4-state vehicle (SPEC §1.6) round-trips through its record and
    /// continues as if never stored.
    #[test]
    fn an_augmented_vehicle_survives_its_record() {
        let mut config = TrackerConfig::default();
        config.vehicle.augment = sideslip_estimator::Augmentation::StiffnessScale;
        let mut vehicle = Vehicle::new(config).unwrap();
        let samples: Vec<_> = (0..60)
            .map(|k| sideslip_proto::Sample {
                t_us: k * 10_000,
                steer: 0.3,
                ax: 0.1,
                yaw_rate: Some(0.3),
                ay: Some(5.0),
                speed: Some(20.0),
            })
            .collect();
        vehicle.process(&samples[..30], &ClockPolicy::unbounded());
        let mut restored = decode_record(&encode_record(&vehicle).unwrap()).unwrap();
        assert_eq!(restored.config().vehicle.augment, config.vehicle.augment);
        assert!(matches!(
            restored.tracker.filter(),
            sideslip_estimator::TrackerFilter::Augmented(_)
        ));
        assert_eq!(
            restored
                .process(&samples[30..], &ClockPolicy::unbounded())
                .estimates,
            vehicle
                .process(&samples[30..], &ClockPolicy::unbounded())
                .estimates
        );
    }

    #[test]
    fn a_format_3_record_is_read() {
        let vehicle = Vehicle::new(TrackerConfig::default()).unwrap();
        let mut bytes = encode_record(&vehicle).unwrap();
        assert_eq!(bytes[0], RECORD_FORMAT);
        // Format 3 has this build's layout with every window part kept,
        // which a default window (none kept) decodes from as well.
        bytes[0] = 3;
        assert_eq!(decode_record(&bytes).unwrap(), vehicle);
    }

    #[test]
    fn a_record_of_another_format_is_refused() {
        let error = decode_record(&[9, 1, 2]).unwrap_err();
        assert!(matches!(error, RecordError::Format { found: 9 }), "{error}");
        assert!(error.to_string().contains("format 9"), "{error}");
        assert!(matches!(decode_record(&[]), Err(RecordError::Empty)));
    }
}
