//! The batch engine end to end, called as `sideslip batch` calls it: its estimates (in lanes, or by a tracker
//! per vehicle) against in-process trackers, bit for bit through the CSV's
//! exact rounding, and its output invariant under shuffling, compression,
//! directory inputs, Parquet, partitions and the memory budget; `--smooth`
//! against the in-process smoother; `--identify` from a wrong config back to
//! the truth, through a config file the service and `--config` accept;
//! `--tune` into the same files, never worsening the innovation objective.

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use flate2::write::GzEncoder;
use sideslip_batch::output::OutputFormat;
use sideslip_batch::{IdentifyOptions, Options};
use sideslip_convert::config_file;
use sideslip_convert::vehicle_config::resolve;
use sideslip_convert::{sample_from_wire, wire_estimate as wire};
use sideslip_estimator::identify::{identify, IdentifyConfig};
use sideslip_estimator::smoother::{smooth, SmootherMethod};
use sideslip_estimator::tune::{objective, TuneConfig};
use sideslip_estimator::{Controls, Model, Sample, SingleTrack, Tracker, TrackerConfig, VehicleParams};
use sideslip_proto::codec;
use sideslip_proto::csvlog::{EstimateLogWriter, SampleLogReader};
use sideslip_proto::parquetlog::{EstimateParquetReader, SampleParquetWriter};
use sideslip_proto::partition::{fnv1a64, Partition};
use sideslip_proto::{VehicleConfig, VehicleId};
use sideslip_sim::{fleet_vehicle, simulate_truth, write_csv, Manoeuvre, Road, Scenario, SensorConfig};

/// A fresh directory for one test.
fn workdir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("batch-tests")
        .join(name);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// The simulated fleet log shared by the tests: 6 vehicles with impulsive
/// sensor noise on the default double lane change, as `sideslip simulate
/// --vehicles 6 --noise impulsive` writes it.
fn fleet_log() -> &'static Path {
    static LOG: OnceLock<PathBuf> = OnceLock::new();
    LOG.get_or_init(|| {
        let log = workdir("fleet").join("fleet.csv");
        let scenario = Scenario::new("double-lane-change".parse::<Manoeuvre>().unwrap(), Road::Dry);
        let sensors = SensorConfig::new("impulsive".parse().unwrap());
        let truth = simulate_truth(&scenario).unwrap();
        let runs: Vec<_> = (0..6)
            .map(|k| fleet_vehicle(&truth, &sensors, "sim", 1, k).unwrap())
            .collect();
        let mut out = std::io::BufWriter::new(fs::File::create(&log).unwrap());
        write_csv(&mut out, &runs).unwrap();
        out.flush().unwrap();
        log
    })
}

/// The default filter on the linear three-state model (SPEC §1.1–1.3),
/// which the lanes kernel covers and the smoothers run on: the tracker of
/// [`Run::new`], so that the engine's lanes path is what these tests
/// exercise on three states. The default model (Fiala tyre with the
/// stiffness scale, SPEC §1.6) has its own test:
/// `the_default_model_runs_by_trackers_bit_for_bit`.
fn lanes_model() -> TrackerConfig {
    TrackerConfig {
        vehicle: sideslip_estimator::VehicleParams::linear(),
        ..TrackerConfig::default()
    }
}

/// One batch run, set up as `sideslip batch` sets it up from its flags.
struct Run(Options);

impl Run {
    /// `--input input --output output`, every other option at its default.
    fn new(input: &Path, output: &Path) -> Run {
        Run(Options {
            inputs: vec![input.to_path_buf()],
            output: output.to_path_buf(),
            format: OutputFormat::choose(None, output).unwrap(),
            tracker: lanes_model(),
            smooth: None,
            identify: None,
            partition: Partition { index: 0, count: 1 },
            jobs: 2,
            memory_budget: 512 << 20,
            bucket_bits: None,
            progress: false,
        })
    }
    fn jobs(mut self, jobs: usize) -> Run {
        self.0.jobs = jobs;
        self
    }
    fn partition(mut self, partition: &str) -> Run {
        self.0.partition = partition.parse().unwrap();
        self
    }
    fn memory_budget_mb(mut self, mb: u64) -> Run {
        self.0.memory_budget = mb << 20;
        self
    }
    fn bucket_bits(mut self, bits: u32) -> Run {
        self.0.bucket_bits = Some(bits);
        self
    }
    fn config(mut self, path: &Path) -> Run {
        self.0.tracker = config_file::load(path).unwrap();
        self
    }
    fn filter(mut self, kind: &str) -> Run {
        self.0.tracker.filter.kind = kind.parse().unwrap();
        self
    }
    fn format(mut self, format: OutputFormat) -> Run {
        self.0.format = format;
        self
    }
    fn smooth(mut self, method: SmootherMethod) -> Run {
        self.0.smooth = Some(method);
        self
    }
    fn identify(mut self, dir: &Path) -> Run {
        self.0.identify = Some(IdentifyOptions {
            dir: dir.to_path_buf(),
            config: IdentifyConfig::default(),
            tune: None,
        });
        self
    }
    fn tune(mut self) -> Run {
        if let Some(identify) = self.0.identify.as_mut() {
            identify.tune = Some(TuneConfig::default());
        }
        self
    }
    /// Runs the batch; returns its summary, or why it failed.
    fn summary(self) -> Result<sideslip_batch::report::Summary, String> {
        sideslip_batch::run(&self.0)
    }
    /// Runs the batch; returns its summary as `sideslip batch` prints it.
    fn run(self) -> String {
        match sideslip_batch::run(&self.0) {
            Ok(summary) => summary.render(),
            Err(e) => panic!("the batch run failed: {e}"),
        }
    }
}

/// The samples of each vehicle of a log in time order, vehicles by
/// (FNV-1a 64 of the id, id): the order the output documents.
fn samples_by_vehicle(log: &Path) -> Vec<(VehicleId, Vec<Sample>)> {
    let reader = SampleLogReader::new(std::io::BufReader::new(fs::File::open(log).unwrap())).unwrap();
    let mut by_vehicle: BTreeMap<(u64, VehicleId), Vec<Sample>> = BTreeMap::new();
    for rec in reader {
        let rec = rec.unwrap();
        let key = (fnv1a64(rec.vehicle_id.as_str().as_bytes()), rec.vehicle_id);
        by_vehicle
            .entry(key)
            .or_default()
            .push(sample_from_wire(&rec.sample));
    }
    by_vehicle
        .into_iter()
        .map(|((_, id), mut samples)| {
            samples.sort_by_key(|s| s.t_us);
            (id, samples)
        })
        .collect()
}

/// The documented output of a log: one in-process tracker per vehicle over
/// its samples in time order, vehicles by (FNV-1a 64 of the id, id).
fn reference_output(log: &Path, config: TrackerConfig) -> Vec<u8> {
    let mut w = EstimateLogWriter::new(Vec::new()).unwrap();
    for (id, samples) in samples_by_vehicle(log) {
        let mut tracker = Tracker::new(config).unwrap();
        for s in &samples {
            w.write(&id, &wire(&tracker.step(s).unwrap())).unwrap();
        }
    }
    w.into_inner().unwrap()
}

/// A CSV table's rows by their `vehicle_id`, each row by column name.
fn table_by_vehicle(table: &str) -> BTreeMap<String, BTreeMap<&str, String>> {
    let mut rows = table.lines();
    let header: Vec<&str> = rows.next().unwrap().split(',').collect();
    rows.map(|line| {
        let fields: Vec<String> = line.splitn(header.len(), ',').map(str::to_owned).collect();
        let row: BTreeMap<&str, String> = header.iter().copied().zip(fields).collect();
        (row["vehicle_id"].clone(), row)
    })
    .collect()
}

/// The log's data lines, and its header.
fn split_log(log: &Path) -> (String, Vec<String>) {
    let text = fs::read_to_string(log).unwrap();
    let mut lines = text.lines().map(str::to_owned);
    let header = lines.next().unwrap();
    (header, lines.collect())
}

fn write_log(path: &Path, header: &str, lines: &[String]) {
    let mut text = format!("{header}\n");
    for l in lines {
        text.push_str(l);
        text.push('\n');
    }
    fs::write(path, text).unwrap();
}

/// A deterministic shuffle.
fn shuffle<T>(items: &mut [T], seed: u64) {
    let mut k = seed;
    for i in (1..items.len()).rev() {
        k = k
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        items.swap(i, ((k >> 33) % (i as u64 + 1)) as usize);
    }
}

#[test]
fn the_default_model_runs_by_trackers_bit_for_bit() {
    let dir = workdir("default-model");
    let out = dir.join("estimates.csv");
    let mut run = Run::new(fleet_log(), &out);
    run.0.tracker = TrackerConfig::default();
    run.run();
    assert!(
        fs::read(&out).unwrap() == reference_output(fleet_log(), TrackerConfig::default()),
        "batch output (default model) differs from in-process trackers"
    );
}

#[test]
fn estimates_equal_in_process_trackers_bit_for_bit() {
    let dir = workdir("reference");
    let out = dir.join("estimates.csv");
    let stderr = Run::new(fleet_log(), &out).run();
    let expected = reference_output(fleet_log(), lanes_model());
    assert!(
        fs::read(&out).unwrap() == expected,
        "batch output (lanes) differs from in-process trackers"
    );
    assert!(
        stderr.contains("batch: 6 vehicles, 12000 samples, 12000 estimates"),
        "{stderr}"
    );
    assert!(
        stderr.contains("estimates: filtered by imcc-aickf, 6 vehicles stepped together in lanes"),
        "{stderr}"
    );
    assert!(stderr.contains("rejected rows: none"), "{stderr}");
    // Each vehicle's rows are in time order in the log: none was sorted.
    assert!(
        stderr.contains("6 vehicles already in time order (not sorted), 0 sorted"),
        "{stderr}"
    );
}

#[test]
fn shuffled_rows_give_the_same_output() {
    let dir = workdir("shuffled");
    let (header, mut lines) = split_log(fleet_log());
    shuffle(&mut lines, 42);
    let shuffled = dir.join("shuffled.csv");
    write_log(&shuffled, &header, &lines);
    let out = dir.join("estimates.csv");
    let stderr = Run::new(&shuffled, &out).jobs(2).run();
    assert!(fs::read(&out).unwrap() == reference_output(fleet_log(), lanes_model()));
    // The sorted path, where the test above took the one that skips it.
    assert!(
        stderr.contains("0 vehicles already in time order (not sorted), 6 sorted"),
        "{stderr}"
    );
}

#[test]
fn gzip_and_directory_inputs_give_the_same_output() {
    let dir = workdir("directory");
    let (header, mut lines) = split_log(fleet_log());
    shuffle(&mut lines, 7);
    // Rows of every vehicle in both files; one of them compressed, deeper.
    let (first, second) = lines.split_at(lines.len() / 3);
    let logs = dir.join("logs");
    fs::create_dir_all(logs.join("day-2")).unwrap();
    write_log(&logs.join("day-1.csv"), &header, first);
    let mut gz = GzEncoder::new(Vec::new(), flate2::Compression::fast());
    writeln!(gz, "{header}").unwrap();
    for l in second {
        writeln!(gz, "{l}").unwrap();
    }
    fs::write(logs.join("day-2").join("rest.csv.gz"), gz.finish().unwrap()).unwrap();
    fs::write(logs.join("notes.txt"), "not a log").unwrap();
    let expected = reference_output(fleet_log(), lanes_model());

    let out = dir.join("from-dir.csv");
    let stderr = Run::new(&logs, &out).run();
    assert!(stderr.contains("of 2 file(s)"), "{stderr}");
    assert!(fs::read(&out).unwrap() == expected);

    // The gzip'd file alone is a partial log: compare with its reference.
    let alone = dir.join("gz-alone.csv");
    let gz_path = logs.join("day-2").join("rest.csv.gz");
    Run::new(&gz_path, &alone).run();
    let plain = dir.join("rest.csv");
    write_log(&plain, &header, second);
    assert!(fs::read(&alone).unwrap() == reference_output(&plain, lanes_model()));
}

/// An estimate log (CSV or Parquet) as CSV bytes.
fn as_csv(path: &Path) -> Vec<u8> {
    if path.extension().is_some_and(|e| e == "parquet") {
        let mut w = EstimateLogWriter::new(Vec::new()).unwrap();
        for rec in EstimateParquetReader::new(fs::File::open(path).unwrap()).unwrap() {
            w.write_record(&rec.unwrap()).unwrap();
        }
        w.into_inner().unwrap()
    } else {
        fs::read(path).unwrap()
    }
}

#[test]
fn parquet_input_and_output_equal_the_csv_run() {
    let dir = workdir("parquet");
    let expected = reference_output(fleet_log(), lanes_model());
    // Parquet output from CSV input.
    let out = dir.join("estimates.parquet");
    Run::new(fleet_log(), &out).run();
    assert!(as_csv(&out) == expected);
    // Parquet input (shuffled, with truth columns, in row groups of 997
    // rows that the workers read in parallel), CSV and Parquet output.
    let reader = SampleLogReader::new(std::io::BufReader::new(fs::File::open(fleet_log()).unwrap())).unwrap();
    let mut records: Vec<_> = reader.map(Result::unwrap).collect();
    shuffle(&mut records, 3);
    let input = dir.join("fleet.parquet");
    let mut w = SampleParquetWriter::with_row_groups(fs::File::create(&input).unwrap(), true, 997).unwrap();
    for r in &records {
        w.write(r).unwrap();
    }
    w.finish().unwrap();
    let csv_out = dir.join("from-parquet.csv");
    let mut read = Vec::new();
    for jobs in [1, 3] {
        let summary = Run::new(&input, &csv_out).jobs(jobs).summary().unwrap();
        assert_eq!(summary.rows, records.len() as u64);
        read.push(summary.input.read_bytes);
        assert!(fs::read(&csv_out).unwrap() == expected, "--jobs {jobs}");
    }
    // The parallel readers read the bytes one reader does, each row group's
    // once: the footer twice (the check before the run, then the read) and
    // the three truth columns not at all.
    let len = fs::metadata(&input).unwrap().len();
    assert_eq!(read[0], read[1]);
    assert!(
        read[0] > len / 2 && read[0] < len * 11 / 10,
        "{read:?} bytes read of {len}"
    );
    let pq_out = dir.join("from-parquet.out");
    Run::new(&input, &pq_out).format(OutputFormat::Parquet).run();
    let renamed = dir.join("from-parquet.parquet");
    fs::rename(&pq_out, &renamed).unwrap();
    assert!(as_csv(&renamed) == expected);
}

#[test]
fn partitions_split_the_fleet_and_their_union_is_the_single_run() {
    let dir = workdir("partition");
    let whole = dir.join("whole.csv");
    Run::new(fleet_log(), &whole).run();
    let whole_text = fs::read_to_string(&whole).unwrap();
    let whole_lines: Vec<&str> = whole_text.lines().skip(1).collect();
    let n = 3;
    let mut union: Vec<String> = Vec::new();
    let mut owners: BTreeMap<String, u64> = BTreeMap::new();
    for i in 0..n {
        let out = dir.join(format!("part-{i}.csv"));
        let partition = format!("{i}/{n}");
        Run::new(fleet_log(), &out).partition(&partition).run();
        let text = fs::read_to_string(&out).unwrap();
        let lines: Vec<&str> = text.lines().skip(1).collect();
        // Each partition's output is a subsequence of the whole run's.
        let mut rest = whole_lines.iter();
        for line in &lines {
            assert!(
                rest.any(|w| w == line),
                "partition {i} is not a subsequence of the whole run"
            );
        }
        for line in &lines {
            let id = line.split(',').next().unwrap().to_owned();
            assert_eq!(fnv1a64(id.as_bytes()) % n, i, "{id} in the wrong partition");
            assert_eq!(*owners.entry(id).or_insert(i), i);
        }
        union.extend(lines.iter().map(|l| (*l).to_owned()));
    }
    assert!(
        owners.len() == 6 && (0..n).all(|i| owners.values().any(|&p| p == i)),
        "{owners:?}"
    );
    let mut whole_sorted: Vec<String> = whole_lines.iter().map(|l| (*l).to_owned()).collect();
    whole_sorted.sort();
    union.sort();
    assert!(
        union == whole_sorted,
        "the union of the partitions is not the whole run"
    );
}

#[test]
fn bad_rows_are_counted_by_reason_with_file_and_line() {
    let dir = workdir("bad-rows");
    let log = dir.join("bad.csv");
    let text = "vehicle_id,t,steer,ax,yaw_rate,ay,speed\n\
                car-1,0.00,0.1,0.0,0.01,0.2,20.0\n\
                car-1,0.01,abc,0.0,0.01,0.2,20.0\n\
                car-1,0.02,NaN,0.0,0.01,0.2,20.0\n\
                car 1,0.03,0.1,0.0,0.01,0.2,20.0\n\
                \n\
                car-1,0.04,0.1,0.0,NaN,0.2,20.0\n\
                car-1,0.04,0.1,0.0,0.01,0.2,20.0\n\
                car-1,0.05,0.1,0.0\n\
                car-1,0.06,0.1,0.0,0.01,0.2,20.0\n\
                car-2,0.06,0.1,0.0,0.01,0.2,20.0\n";
    fs::write(&log, text).unwrap();
    let out = dir.join("estimates.csv");
    let stderr = Run::new(&log, &out).run();
    let name = log.display().to_string();
    for (reason, line) in [
        ("bad_number", 3),
        ("non_finite_input", 4),
        ("invalid_vehicle_id", 5),
        ("duplicate", 8),
        ("malformed_row", 9),
    ] {
        assert!(
            stderr.contains(&format!("  {reason}: 1\n")),
            "{reason}:\n{stderr}"
        );
        assert!(
            stderr.contains(&format!("    {name}:{line}: ")),
            "{reason} at line {line}:\n{stderr}"
        );
    }
    assert!(stderr.contains("rejected rows: 5"), "{stderr}");
    // The NaN yaw rate is an absent channel, not a rejection: lines 2, 7,
    // 10 and 11 are estimated.
    let written = fs::read_to_string(&out).unwrap();
    assert_eq!(written.lines().count(), 1 + 4, "{written}");
    assert!(
        stderr.contains("2 vehicles, 5 samples, 4 estimates from 9 rows"),
        "{stderr}"
    );
}

#[test]
fn a_tiny_memory_budget_forces_the_external_sort_and_gives_the_same_output() {
    let dir = workdir("external");
    let (header, mut lines) = split_log(fleet_log());
    shuffle(&mut lines, 11);
    let shuffled = dir.join("shuffled.csv");
    write_log(&shuffled, &header, &lines);
    let out = dir.join("estimates.csv");
    let stderr = Run::new(&shuffled, &out)
        .memory_budget_mb(1)
        .jobs(1)
        .bucket_bits(0)
        .run();
    assert!(
        stderr.contains("sort: 1 buckets, 1 sorted by external merge"),
        "{stderr}"
    );
    assert!(fs::read(&out).unwrap() == reference_output(fleet_log(), lanes_model()));
}

#[test]
fn a_config_file_sets_every_vehicle_s_tracker() {
    let dir = workdir("config");
    let config = dir.join("vehicle.toml");
    fs::write(
        &config,
        "[vehicle]\nmass = 1650.0\n[filter]\nkind = \"ckf\"\nmax_gap = 0.25\n",
    )
    .unwrap();
    let out = dir.join("estimates.csv");
    Run::new(fleet_log(), &out).config(&config).run();
    let mut expected = TrackerConfig::with_kind(sideslip_estimator::FilterKind::Ckf);
    expected.vehicle.mass = 1650.0;
    expected.max_gap = 0.25;
    assert!(fs::read(&out).unwrap() == reference_output(fleet_log(), expected));
    // --filter overrides the file's kind.
    let out = dir.join("ukf.csv");
    Run::new(fleet_log(), &out).config(&config).filter("ukf").run();
    expected.filter.kind = sideslip_estimator::FilterKind::Ukf;
    assert!(fs::read(&out).unwrap() == reference_output(fleet_log(), expected));
}

#[test]
fn smoothed_estimates_equal_the_in_process_smoother() {
    sideslip_estimator::smoother::use_sequential_linear_algebra();
    let dir = workdir("smooth");
    let config = lanes_model();
    let log = fleet_log();
    for method in [SmootherMethod::Rts, SmootherMethod::gauss_newton()] {
        let out = dir.join(format!("{}.csv", method.name()));
        let stderr = Run::new(log, &out).smooth(method).run();
        let mut w = EstimateLogWriter::new(Vec::new()).unwrap();
        for (id, samples) in samples_by_vehicle(fleet_log()) {
            for e in smooth(&config, method, &samples).unwrap() {
                w.write(&id, &wire(&e.unwrap())).unwrap();
            }
        }
        assert!(
            fs::read(&out).unwrap() == w.into_inner().unwrap(),
            "--smooth {}: output differs from the in-process smoother",
            method.name()
        );
        assert!(
            stderr.contains(&format!(
                "estimates: SMOOTHED by {} behind the imcc-aickf filter (6 vehicles,",
                method.name()
            )),
            "{stderr}"
        );
    }
}

/// A small deterministic normal generator for the identification log.
struct Normal(u64);

impl Normal {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn next(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// A sample-log row (SPEC §7) of `vehicle` at `k`·10 ms.
fn log_row(vehicle: &str, k: i64, s: &Sample) -> String {
    let channel = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
    format!(
        "{vehicle},{}.{:02},{},{},{},{},{}",
        k / 100,
        k % 100,
        s.steer,
        s.ax,
        channel(s.yaw_rate),
        channel(s.ay),
        channel(s.speed)
    )
}

/// `steps` samples at 100 Hz of a vehicle with the default parameters,
/// generated by exactly the tracker's discrete single-track model (Euler,
/// the previous sample's inputs held) through two sines of steering at
/// about 20 m/s, with Gaussian sensor noise; `steering` scales the steering
/// (0: a straight line, which cannot be identified).
fn model_vehicle(steps: i64, seed: u64, steering: f64) -> Vec<Sample> {
    let params = VehicleParams::default();
    let model = SingleTrack::new(params);
    let mut noise = Normal(seed);
    let mut truth = nalgebra::Vector3::new(0.0, 0.0, 20.0);
    let mut previous = Controls::default();
    (0..steps)
        .map(|k| {
            let t = k as f64 * 0.01;
            let controls = Controls {
                steer: steering
                    * (0.04 * (2.0 * std::f64::consts::PI * 0.4 * t).sin() + 0.01 * (1.3 * t).cos()),
                ax: 0.3 * (0.2 * t).sin(),
            };
            if k > 0 {
                truth = model.transition(&truth, &previous, 0.01);
            }
            previous = controls;
            let z = model.measure(&truth, &controls);
            Sample {
                t_us: k * 10_000,
                steer: controls.steer * params.steering_ratio,
                ax: controls.ax,
                yaw_rate: Some(z[0] + 0.002 * noise.next()),
                ay: Some(z[1] + 0.05 * noise.next()),
                speed: Some(z[2] + 0.05 * noise.next()),
            }
        })
        .collect()
}

#[test]
fn identified_configs_round_trip_through_the_service_s_resolve_and_batch_config() {
    sideslip_estimator::smoother::use_sequential_linear_algebra();
    let dir = workdir("identify");
    let vehicles = [("car-a", 1.0), ("car-b", 0.8), ("straight", 0.0)];
    let mut lines = Vec::new();
    for (n, (id, steering)) in vehicles.iter().enumerate() {
        for (k, s) in model_vehicle(3000, 17 + n as u64, *steering).iter().enumerate() {
            lines.push(log_row(id, k as i64, s));
        }
    }
    shuffle(&mut lines, 5);
    let log = dir.join("model.csv");
    write_log(&log, "vehicle_id,t,steer,ax,yaw_rate,ay,speed", &lines);
    // The configured stiffnesses are 30 % low: the fit must find the truth.
    let wrong = dir.join("wrong.toml");
    let truth = VehicleParams::default();
    fs::write(
        &wrong,
        format!(
            "[vehicle]\ncornering_front = {}\ncornering_rear = {}\n",
            0.7 * truth.cornering_front,
            0.7 * truth.cornering_rear
        ),
    )
    .unwrap();
    let mut wrong_config = TrackerConfig::default();
    wrong_config.vehicle.cornering_front = 0.7 * truth.cornering_front;
    wrong_config.vehicle.cornering_rear = 0.7 * truth.cornering_rear;
    let configs = dir.join("configs");
    let out = dir.join("estimates.csv");
    let stderr = Run::new(&log, &out).config(&wrong).identify(&configs).run();
    assert!(
        stderr.contains("identification: 2 of 3 vehicles identified"),
        "{stderr}"
    );
    assert!(
        stderr.contains("not identified: 1 (no_excitation: 1)"),
        "{stderr}"
    );
    assert!(
        stderr.contains("straight: the log has too little lateral excitation"),
        "{stderr}"
    );
    // The estimates are still made with the configured parameters.
    assert!(fs::read(&out).unwrap() == reference_output(&log, wrong_config));

    let table = fs::read_to_string(configs.join("identification.csv")).unwrap();
    let rows = table_by_vehicle(&table);
    assert_eq!(rows.len(), 3, "{table}");
    assert_eq!(rows["straight"]["status"], "no_excitation");
    assert_eq!(rows["straight"]["config"], "");
    assert!(!configs.join("straight.json").exists());

    for (id, samples) in samples_by_vehicle(&log) {
        if id.as_str() == "straight" {
            continue;
        }
        let fit = identify(&wrong_config, &IdentifyConfig::default(), &samples).unwrap();
        for (name, interval, value) in [
            ("c_f", fit.cornering_front, truth.cornering_front),
            ("c_r", fit.cornering_rear, truth.cornering_rear),
        ] {
            assert!(
                (interval.estimate / value - 1.0).abs() < 0.03,
                "{id}: {name} {interval:?} is not the truth {value}"
            );
        }
        let row = &rows[id.as_str()];
        assert_eq!(row["status"], "identified");
        assert_eq!(row["config"], format!("{id}.json"));
        assert_eq!(row["rows"], "3000");
        assert_eq!(
            row["cornering_front"].parse::<f64>().unwrap(),
            fit.cornering_front.estimate
        );
        assert_eq!(
            row["cornering_rear_upper"].parse::<f64>().unwrap(),
            fit.cornering_rear.upper
        );
        assert_eq!(row["yaw_inertia"].parse::<f64>().unwrap(), truth.yaw_inertia);
        assert_eq!(row["yaw_inertia_lower"], "");

        // The file is the wire's VehicleConfig JSON: the client's decoder
        // reads it, the service's resolve accepts it, and it holds the fit.
        let path = configs.join(format!("{id}.json"));
        let bytes = fs::read(&path).unwrap();
        let wire: VehicleConfig = codec::decode(&bytes, codec::JSON_ENCODING).unwrap();
        let resolved = resolve(&wire, &TrackerConfig::default()).unwrap();
        let mut fitted = wrong_config;
        fitted.vehicle = fit.params;
        assert_eq!(resolved, fitted, "{id}");

        // And `sideslip batch --config` runs with it.
        let refit = dir.join(format!("{id}-estimates.csv"));
        Run::new(&log, &refit).config(&path).run();
        assert!(
            fs::read(&refit).unwrap() == reference_output(&log, fitted),
            "{id}"
        );
    }
}

#[test]
fn tuned_configs_decode_and_do_not_worsen_the_innovation_objective() {
    sideslip_estimator::smoother::use_sequential_linear_algebra();
    let dir = workdir("tune");
    let mut lines = Vec::new();
    for (n, (id, steering)) in [("car-a", 1.0), ("straight", 0.0)].iter().enumerate() {
        for (k, s) in model_vehicle(3000, 31 + n as u64, *steering).iter().enumerate() {
            lines.push(log_row(id, k as i64, s));
        }
    }
    let log = dir.join("model.csv");
    write_log(&log, "vehicle_id,t,steer,ax,yaw_rate,ay,speed", &lines);
    let configs = dir.join("configs");
    let out = dir.join("estimates.csv");
    let stderr = Run::new(&log, &out).identify(&configs).tune().run();
    assert!(
        stderr.contains("tuning: noise fitted for 2 of 2 vehicles"),
        "{stderr}"
    );
    let table = fs::read_to_string(configs.join("tuning.csv")).unwrap();
    let rows = table_by_vehicle(&table);
    assert_eq!(rows.len(), 2, "{table}");
    let defaults = TrackerConfig::default();
    let options = TuneConfig::default();
    for (id, samples) in samples_by_vehicle(&log) {
        let row = &rows[id.as_str()];
        assert!(
            ["tuned", "budget_exhausted"].contains(&row["status"].as_str()),
            "{row:?}"
        );
        // Straight: no stiffness fit, but the noise fit still gives a file.
        assert_eq!(row["config"], format!("{id}.json"));
        let bytes = fs::read(configs.join(format!("{id}.json"))).unwrap();
        let wire: VehicleConfig = codec::decode(&bytes, codec::JSON_ENCODING).unwrap();
        let tuned = resolve(&wire, &defaults).unwrap();
        assert_eq!(
            tuned.filter.measurement_noise[1],
            row["r_lateral_acceleration"].parse::<f64>().unwrap()
        );
        assert_eq!(
            tuned.filter.kind, defaults.filter.kind,
            "the configured kind is kept"
        );
        // Scored with the configured stiffnesses' start and the tuned config.
        let mut start = tuned;
        start.filter = defaults.filter;
        let before = objective(&start, &options, &samples).unwrap().value;
        let after = objective(&tuned, &options, &samples).unwrap().value;
        assert!(after < before, "{id}: {after} vs {before}");
        let reported = row["objective"].parse::<f64>().unwrap();
        assert!(
            (after - reported).abs() <= 1e-12 * reported.abs().max(1.0),
            "{id}: {after} vs {reported}"
        );
        // The sensor noise of model_vehicle is 0.002 rad/s and 0.05 m/s².
        let r = tuned.filter.measurement_noise;
        assert!(
            (r[0] / 0.002_f64.powi(2)).ln().abs() < 1.5_f64.ln(),
            "{id}: {r:?}"
        );
        assert!((r[1] / 0.05_f64.powi(2)).ln().abs() < 1.5_f64.ln(), "{id}: {r:?}");
        // And `sideslip batch --config` runs with it.
        let path = configs.join(format!("{id}.json"));
        Run::new(&log, &dir.join(format!("{id}-estimates.csv")))
            .config(&path)
            .run();
    }
}

#[test]
fn an_input_that_is_not_a_sample_log_stops_the_run_with_its_name() {
    let dir = workdir("not-a-log");
    let log = dir.join("other.csv");
    fs::write(&log, "a,b,c\n1,2,3\n").unwrap();
    let error = sideslip_batch::run(&Run::new(&log, &dir.join("out.csv")).0).unwrap_err();
    assert!(
        error.contains("other.csv") && error.contains("vehicle_id"),
        "{error}"
    );
    assert!(!dir.join("out.csv").exists());
}

/// A fleet log of `vehicles` short model vehicles (`steps` samples each at
/// 100 Hz), written in time order with the vehicles interleaved, as a
/// fleet's logger writes it.
fn interleaved_fleet_log(path: &Path, vehicles: u64, steps: i64) {
    let runs: Vec<(String, Vec<Sample>)> = (0..vehicles)
        .map(|v| (format!("car-{v:05}"), model_vehicle(steps, v + 1, 1.0)))
        .collect();
    let mut text = String::from("vehicle_id,t,steer,ax,yaw_rate,ay,speed\n");
    for k in 0..steps {
        for (id, samples) in &runs {
            text.push_str(&log_row(id, k, &samples[k as usize]));
            text.push('\n');
        }
    }
    fs::write(path, text).unwrap();
}

fn repartitioned(input: &Path, output: &Path, buckets: u64) -> String {
    let options = sideslip_batch::repartition::RepartitionOptions {
        inputs: vec![input.to_path_buf()],
        output: output.to_path_buf(),
        buckets,
        memory_budget: 64 << 20,
    };
    match sideslip_batch::repartition::repartition(&options) {
        Ok(summary) => summary.render(),
        Err(e) => panic!("repartition failed: {e}"),
    }
}

#[test]
fn partitions_of_a_bucketed_layout_read_only_their_share_and_give_the_same_estimates() {
    let dir = workdir("layout");
    let log = dir.join("fleet.csv");
    interleaved_fleet_log(&log, 3000, 10);
    let whole = dir.join("whole.csv");
    Run::new(&log, &whole).run();
    let whole_text = fs::read_to_string(&whole).unwrap();
    let whole_lines: Vec<&str> = whole_text.lines().skip(1).collect();
    assert_eq!(whole_lines.len(), 30_000);

    let layout = dir.join("layout");
    let stderr = repartitioned(&log, &layout, 8);
    assert!(
        stderr.contains("repartition: 30000 of 30000 rows of 1 file(s) into 8 buckets"),
        "{stderr}"
    );
    for k in 0..8 {
        assert!(layout
            .join(format!("bucket={k}"))
            .join("part-00000.parquet")
            .is_file());
    }
    // The whole layout gives the bytes of the whole log, without a sort.
    let from_layout = dir.join("from-layout.csv");
    let summary = Run::new(&layout, &from_layout).summary().unwrap();
    assert!(fs::read(&from_layout).unwrap() == whole_text.as_bytes());
    assert_eq!(
        (summary.sort.sorted, summary.sort.in_order),
        (0, 3000),
        "{:?}",
        summary.sort
    );
    assert!(summary.input.warnings.is_empty());
    let total = summary.input.total_bytes;
    assert!(
        summary.input.read_bytes as f64 >= 0.9 * total as f64,
        "{:?}",
        summary.input
    );

    for n in [2u64, 4, 8] {
        for i in 0..n {
            let out = dir.join(format!("part-{i}-of-{n}.csv"));
            let summary = Run::new(&layout, &out)
                .partition(&format!("{i}/{n}"))
                .summary()
                .unwrap();
            let input = &summary.input;
            assert_eq!(input.total_bytes, total);
            assert!(
                input.read_bytes as f64 <= 1.1 * total as f64 / n as f64,
                "partition {i}/{n} read {} of {total} bytes",
                input.read_bytes
            );
            assert_eq!(input.layouts[0].read.len() as u64, 8 / n);
            assert!(input.warnings.is_empty(), "{:?}", input.warnings);
            assert!(
                summary.render().contains(&format!("{} of 8 buckets read", 8 / n)),
                "{}",
                summary.render()
            );
            let text = fs::read_to_string(&out).unwrap();
            let expected: Vec<&str> = whole_lines
                .iter()
                .copied()
                .filter(|l| fnv1a64(l.split(',').next().unwrap().as_bytes()) % n == i)
                .collect();
            let lines: Vec<&str> = text.lines().skip(1).collect();
            assert!(!lines.is_empty());
            assert!(
                lines == expected,
                "partition {i}/{n} differs from the whole run's share"
            );
        }
    }

    // 3 does not divide 8: every bucket is read, with a warning, and the
    // estimates are still the partition's.
    let out = dir.join("part-1-of-3.csv");
    let summary = Run::new(&layout, &out).partition("1/3").summary().unwrap();
    assert_eq!(summary.input.layouts[0].read.len(), 8);
    assert_eq!(summary.input.warnings.len(), 1);
    assert!(summary.render().contains("warning: "), "{}", summary.render());
    let text = fs::read_to_string(&out).unwrap();
    let expected: Vec<&str> = whole_lines
        .iter()
        .copied()
        .filter(|l| fnv1a64(l.split(',').next().unwrap().as_bytes()) % 3 == 1)
        .collect();
    assert!(text.lines().skip(1).collect::<Vec<_>>() == expected);

    // Unbucketed input: partitions read everything, as before.
    let out = dir.join("plain-0-of-4.csv");
    let summary = Run::new(&log, &out).partition("0/4").summary().unwrap();
    assert!(summary.input.layouts.is_empty());
    assert!(summary.input.read_bytes >= summary.input.total_bytes);
}

#[test]
fn a_damaged_bucketed_layout_is_refused_with_a_clear_error() {
    let dir = workdir("layout-damaged");
    let log = dir.join("fleet.csv");
    interleaved_fleet_log(&log, 40, 5);
    let out = dir.join("out.csv");
    // A gap in the buckets.
    let gap = dir.join("gap");
    repartitioned(&log, &gap, 4);
    fs::remove_dir_all(gap.join("bucket=2")).unwrap();
    let err = Run::new(&gap, &out).summary().unwrap_err();
    assert!(
        err.contains("must be bucket=0 … bucket=2; found bucket=0, 1, 3"),
        "{err}"
    );
    // The last bucket lost: B looks like 3, and the rows say otherwise.
    let short = dir.join("short");
    repartitioned(&log, &short, 4);
    fs::remove_dir_all(short.join("bucket=3")).unwrap();
    let err = Run::new(&short, &out).summary().unwrap_err();
    assert!(err.contains("not a layout `sideslip repartition` wrote"), "{err}");
    // Logs beside the buckets.
    let mixed = dir.join("mixed");
    repartitioned(&log, &mixed, 2);
    fs::copy(&log, mixed.join("extra.csv")).unwrap();
    let err = Run::new(&mixed, &out).summary().unwrap_err();
    assert!(err.contains("also holds"), "{err}");
    // An existing output directory is never overwritten.
    let options = sideslip_batch::repartition::RepartitionOptions {
        inputs: vec![log.clone()],
        output: mixed.clone(),
        buckets: 2,
        memory_budget: 64 << 20,
    };
    let err = sideslip_batch::repartition::repartition(&options).unwrap_err();
    assert!(err.contains("exists"), "{err}");
}

#[test]
fn parquet_time_columns_of_other_tools_give_the_same_estimates() {
    use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray};
    use std::sync::Arc;
    // The fleet log as pandas writes it: float64 seconds.
    let dir = workdir("float-time");
    let reader = SampleLogReader::new(std::io::BufReader::new(fs::File::open(fleet_log()).unwrap())).unwrap();
    let records: Vec<_> = reader.map(Result::unwrap).collect();
    let floats = |f: &dyn Fn(&sideslip_proto::Sample) -> Option<f64>| -> ArrayRef {
        Arc::new(Float64Array::from(
            records.iter().map(|r| f(&r.sample)).collect::<Vec<_>>(),
        ))
    };
    let batch = RecordBatch::try_from_iter(vec![
        (
            "vehicle_id",
            Arc::new(StringArray::from(
                records
                    .iter()
                    .map(|r| r.vehicle_id.as_str().to_owned())
                    .collect::<Vec<_>>(),
            )) as ArrayRef,
        ),
        ("t", floats(&|s| Some(s.t_us as f64 / 1e6))),
        ("steer", floats(&|s| Some(s.steer))),
        ("ax", floats(&|s| Some(s.ax))),
        ("yaw_rate", floats(&|s| s.yaw_rate)),
        ("ay", floats(&|s| s.ay)),
        ("speed", floats(&|s| s.speed)),
    ])
    .unwrap();
    let input = dir.join("pandas.parquet");
    let mut w = parquet::arrow::ArrowWriter::try_new(fs::File::create(&input).unwrap(), batch.schema(), None)
        .unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();
    let out = dir.join("estimates.csv");
    let stderr = Run::new(&input, &out).run();
    assert!(stderr.contains("rejected rows: none"), "{stderr}");
    assert!(fs::read(&out).unwrap() == reference_output(fleet_log(), lanes_model()));
}
