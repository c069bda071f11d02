//! CSV logs: header handling, missing channels, bad numbers, time rounding,
//! per-row errors, writer/reader round-trips.

use proptest::prelude::*;
use sideslip_proto::csvlog::{
    format_f64, micros_to_seconds, push_micros, seconds_to_micros, CsvErrorKind, EstimateLogReader,
    EstimateLogWriter, EstimateRecord, SampleLogReader, SampleLogWriter, SampleRecord, Truth,
};
use sideslip_proto::{golden, Sample, VehicleId};

fn read_samples(text: &str) -> Vec<Result<SampleRecord, sideslip_proto::csvlog::CsvError>> {
    SampleLogReader::new(text.as_bytes()).expect("header").collect()
}

#[test]
fn time_rounding() {
    assert_eq!(seconds_to_micros("0.0000005"), Some(1));
    assert_eq!(seconds_to_micros("0.0000004999999"), Some(0));
    assert_eq!(seconds_to_micros("1.2345675"), Some(1_234_568));
    assert_eq!(seconds_to_micros("1.2345674"), Some(1_234_567));
    assert_eq!(seconds_to_micros("-1.2345675"), Some(-1_234_568));
    assert_eq!(seconds_to_micros("2"), Some(2_000_000));
    assert_eq!(seconds_to_micros("2."), Some(2_000_000));
    assert_eq!(seconds_to_micros(".5"), Some(500_000));
    assert_eq!(seconds_to_micros("+0.01"), Some(10_000));
    assert_eq!(seconds_to_micros("1e-6"), Some(1));
    assert_eq!(seconds_to_micros("1.5E3"), Some(1_500_000_000));
    assert_eq!(seconds_to_micros("0.000000"), Some(0));
    assert_eq!(seconds_to_micros("-0"), Some(0));
    assert_eq!(
        seconds_to_micros("000123.4560000000000000000000001"),
        Some(123_456_000)
    );
    assert_eq!(seconds_to_micros("9223372036854.775807"), Some(i64::MAX));
    assert_eq!(seconds_to_micros("-9223372036854.775808"), Some(i64::MIN));
    assert_eq!(seconds_to_micros("9223372036854.775808"), None);
    assert_eq!(seconds_to_micros("9223372036854.7758075"), None);
    assert_eq!(seconds_to_micros("1e400"), None);
    assert_eq!(seconds_to_micros("1e-400"), Some(0));
    assert_eq!(seconds_to_micros("1e-401"), None);
    assert_eq!(seconds_to_micros("0e400"), Some(0));
    assert_eq!(seconds_to_micros("0e401"), None);
    for bad in [
        "", ".", "-", "abc", "1.2.3", "1e", "nan", "inf", "1_000", "0x10", "1 2", "--1",
    ] {
        assert_eq!(seconds_to_micros(bad), None, "{bad:?}");
    }
    // The binary-float route (parse, × 1e6, round) gets ties like this wrong.
    let via_float = |s: &str| (s.parse::<f64>().unwrap() * 1e6).round() as i64;
    assert_eq!(seconds_to_micros("0.0079195"), Some(7_920));
    assert_eq!(via_float("0.0079195"), 7_919);
    for us in [
        0,
        1,
        -1,
        999_999,
        1_000_000,
        1_234_568,
        -5_000_001,
        i64::MAX,
        i64::MIN,
    ] {
        assert_eq!(seconds_to_micros(&micros_to_seconds(us)), Some(us), "{us}");
    }
    assert_eq!(micros_to_seconds(2_000_000), "2.0");
    assert_eq!(micros_to_seconds(1_500_000), "1.5");
}

#[test]
fn columns_by_name_in_any_order_with_extras() {
    let text = "speed,ay,extra,yaw_rate,ax,steer,t,vehicle_id\n20.0,0.5,zzz,0.01,-0.1,0.02,1.000001,car-1\n";
    let rows = read_samples(text);
    assert_eq!(rows.len(), 1);
    let r = rows[0].as_ref().unwrap();
    assert_eq!(r.vehicle_id.as_str(), "car-1");
    assert_eq!(
        r.sample,
        Sample {
            t_us: 1_000_001,
            steer: 0.02,
            ax: -0.1,
            yaw_rate: Some(0.01),
            ay: Some(0.5),
            speed: Some(20.0)
        }
    );
    assert_eq!(r.truth, Truth::default());
}

#[test]
fn missing_channels_and_truth() {
    let text = "vehicle_id,t,steer,ax,yaw_rate,ay,speed,true_yaw_rate,true_beta,true_speed\n\
                a,0.0,0,0,,,,0.1,-0.002,20\n\
                a,0.01,0,0,NaN,inf,-inf,,,\n\
                a,0.02,0,0,\"0.5\",1,2,,,\n";
    let rows: Vec<_> = read_samples(text).into_iter().map(Result::unwrap).collect();
    assert_eq!(rows[0].sample.yaw_rate, None);
    assert_eq!(rows[0].sample.ay, None);
    assert_eq!(rows[0].sample.speed, None);
    assert_eq!(
        rows[0].truth,
        Truth {
            yaw_rate: Some(0.1),
            beta: Some(-0.002),
            speed: Some(20.0)
        }
    );
    // Non-finite channels are absent.
    assert_eq!(rows[1].sample.valid_channels(), [None, None, None]);
    assert_eq!(rows[1].sample.yaw_rate, None);
    assert_eq!(rows[1].truth, Truth::default());
    assert_eq!(rows[2].sample.yaw_rate, Some(0.5));
    let reader = SampleLogReader::new(text.as_bytes()).unwrap();
    assert!(reader.has_truth());
}

#[test]
fn bad_rows_do_not_stop_the_file() {
    let text = "vehicle_id,t,steer,ax,yaw_rate,ay,speed\n\
                a,0.00,0.1,0,0.1,0.2,20\n\
                a,0.01,abc,0,0.1,0.2,20\n\
                \n\
                a,0.02,0.1,0,0.1,x,20\n\
                a,0.03,,0,0.1,0.2,20\n\
                a,zero,0.1,0,0.1,0.2,20\n\
                a/b,0.05,0.1,0,0.1,0.2,20\n\
                a,0.06,0.1,0,0.1,0.2\n\
                a,0.07,NaN,0,0.1,0.2,20\n\
                ,0.08,0.1,0,0.1,0.2,20\n\
                a,0.09,0.1,0,0.1,0.2,20\n";
    let rows = read_samples(text);
    assert_eq!(rows.len(), 10);
    assert!(rows[0].is_ok());
    assert!(rows[9].is_ok());
    assert_eq!(rows[9].as_ref().unwrap().sample.t_us, 90_000);
    let errs: Vec<_> = rows[1..9].iter().map(|r| r.clone().unwrap_err()).collect();
    type Expected = (u64, Option<&'static str>, fn(&CsvErrorKind) -> bool);
    let expect: Vec<Expected> = vec![
        (
            3,
            Some("steer"),
            |k| matches!(k, CsvErrorKind::NotANumber(t) if t == "abc"),
        ),
        (
            5,
            Some("ay"),
            |k| matches!(k, CsvErrorKind::NotANumber(t) if t == "x"),
        ),
        (6, Some("steer"), |k| matches!(k, CsvErrorKind::Empty)),
        (7, Some("t"), |k| matches!(k, CsvErrorKind::BadTime(_))),
        (8, Some("vehicle_id"), |k| matches!(k, CsvErrorKind::VehicleId(_))),
        (9, None, |k| {
            matches!(
                k,
                CsvErrorKind::FieldCount {
                    expected: 7,
                    found: 6
                }
            )
        }),
        (10, Some("steer"), |k| matches!(k, CsvErrorKind::NonFinite(_))),
        (11, Some("vehicle_id"), |k| matches!(k, CsvErrorKind::Empty)),
    ];
    for (e, (line, col, kind)) in errs.iter().zip(expect) {
        assert_eq!(e.line, line, "{e}");
        assert_eq!(e.column.as_deref(), col, "{e}");
        assert!(kind(&e.kind), "{e}");
    }
    assert_eq!(
        errs[0].to_string(),
        "line 3, column `steer`: `abc` is not a number"
    );
}

#[test]
fn header_errors() {
    let e = SampleLogReader::new("".as_bytes()).err().unwrap();
    assert_eq!(e.kind, CsvErrorKind::NoHeader);
    let e = SampleLogReader::new("vehicle_id,t,steer,ax,speed\n".as_bytes())
        .err()
        .unwrap();
    assert_eq!(
        e.kind,
        CsvErrorKind::MissingColumns(vec!["yaw_rate".into(), "ay".into()])
    );
    assert!(e.to_string().contains("yaw_rate, ay"), "{e}");
    let e = SampleLogReader::new("vehicle_id,t,t,steer,ax,yaw_rate,ay,speed\n".as_bytes())
        .err()
        .unwrap();
    assert_eq!(e.kind, CsvErrorKind::DuplicateColumn("t".into()));
    // A data line where the header should be.
    let e = SampleLogReader::new("car,0.1,0.2,0.3,,,\n".as_bytes())
        .err()
        .unwrap();
    assert!(matches!(e.kind, CsvErrorKind::MissingColumns(_)));
    let e = EstimateLogReader::new("vehicle_id,t,yaw_rate\n".as_bytes())
        .err()
        .unwrap();
    assert!(matches!(e.kind, CsvErrorKind::MissingColumns(ref c) if c.len() == 11));
}

#[test]
fn bom_crlf_and_blank_lines() {
    let text = "\u{feff}vehicle_id,t,steer,ax,yaw_rate,ay,speed\r\n\r\n a , 0.5 ,0,0,,,\r\n";
    let rows = read_samples(text);
    assert_eq!(rows.len(), 1);
    let r = rows[0].as_ref().unwrap();
    assert_eq!(r.vehicle_id.as_str(), "a");
    assert_eq!(r.sample.t_us, 500_000);
}

#[test]
fn sample_log_round_trip_with_truth() {
    let id = VehicleId::new("car-42").unwrap();
    let recs: Vec<SampleRecord> = golden::sample_batch()
        .samples
        .into_iter()
        .enumerate()
        .map(|(i, sample)| SampleRecord {
            vehicle_id: id.clone(),
            sample,
            truth: Truth {
                yaw_rate: Some(0.1 * i as f64),
                beta: (i != 1).then_some(-1e-7),
                speed: None,
            },
        })
        .collect();
    let mut w = SampleLogWriter::new(Vec::new(), true).unwrap();
    for r in &recs {
        w.write(r).unwrap();
    }
    let bytes = w.into_inner().unwrap();
    let text = String::from_utf8(bytes).unwrap();
    assert!(text.starts_with("vehicle_id,t,steer,ax,yaw_rate,ay,speed,true_yaw_rate,true_beta,true_speed\n"));
    assert!(
        text.contains("car-42,-0.00025,0.5,-0.25,0.125,-1.5,22.5,0.0,-1e-7,\n"),
        "{text}"
    );
    let back: Vec<_> = read_samples(&text).into_iter().map(Result::unwrap).collect();
    assert_eq!(back, recs);
}

#[test]
fn estimate_log_round_trip_and_errors() {
    let id = VehicleId::new("car-42").unwrap();
    let mut w = EstimateLogWriter::new(Vec::new()).unwrap();
    let recs: Vec<EstimateRecord> = golden::estimate_batch()
        .estimates
        .into_iter()
        .map(|estimate| EstimateRecord {
            vehicle_id: id.clone(),
            estimate,
        })
        .collect();
    for r in &recs {
        w.write_record(r).unwrap();
    }
    let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
    assert_eq!(
        text.lines().next().unwrap(),
        "vehicle_id,t,yaw_rate,beta,speed,p11,p12,p13,p22,p23,p33,nis,iterations,flags"
    );
    assert!(text.contains(",7.25,3,672\n"), "{text}");
    assert!(text.contains(",,0,1\n"), "{text}");
    let back: Vec<_> = EstimateLogReader::new(text.as_bytes())
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(back, recs);

    let header = "vehicle_id,t,yaw_rate,beta,speed,p11,p12,p13,p22,p23,p33,nis,iterations,flags\n";
    let bad = format!(
        "{header}a,0,0,0,0,0,0,0,0,0,0,,256,0\na,0,0,0,0,0,0,0,0,0,0,,1,-1\na,0,0,0,0,0,0,0,0,0,,,1,1\n"
    );
    let errs: Vec<_> = EstimateLogReader::new(bad.as_bytes())
        .unwrap()
        .map(|r| r.unwrap_err())
        .collect();
    assert_eq!(errs[0].column.as_deref(), Some("iterations"));
    assert!(matches!(errs[0].kind, CsvErrorKind::NotAnInteger(_)));
    assert_eq!(errs[1].column.as_deref(), Some("flags"));
    assert_eq!(errs[2].column.as_deref(), Some("p33"));
    assert_eq!(errs[2].kind, CsvErrorKind::Empty);
}

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>().prop_filter("finite", |x| x.is_finite()),
        -100.0..100.0f64,
        Just(-0.0),
        Just(5e-324),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_sample_rows_round_trip_exactly(
        t_us in any::<i64>(), steer in finite(), ax in finite(),
        ch in proptest::array::uniform3(proptest::option::of(finite())),
        id in "[A-Za-z0-9._-]{1,128}",
    ) {
        let rec = SampleRecord {
            vehicle_id: VehicleId::new(id).unwrap(),
            sample: Sample { t_us, steer, ax, yaw_rate: ch[0], ay: ch[1], speed: ch[2] },
            truth: Truth::default(),
        };
        let mut w = SampleLogWriter::new(Vec::new(), false).unwrap();
        w.write(&rec).unwrap();
        let bytes = w.into_inner().unwrap();
        let back = SampleLogReader::new(&bytes[..]).unwrap().next().unwrap().unwrap();
        prop_assert_eq!(back.sample.steer.to_bits(), steer.to_bits());
        prop_assert_eq!(back, rec);
    }

    #[test]
    fn decimal_time_matches_exact_rounding(secs in -9_000_000_000i64..9_000_000_000, frac in 0u64..10_000_000_000) {
        // secs.frac with 10 fractional digits; exact µs = round(frac / 10^4).
        let text = format!("{}{}.{frac:010}", if secs < 0 { "-" } else { "" }, secs.unsigned_abs());
        let mag = secs.unsigned_abs() as i64 * 1_000_000 + ((frac + 5_000) / 10_000) as i64;
        let expect = if secs < 0 { -mag } else { mag };
        prop_assert_eq!(seconds_to_micros(&text), Some(expect));
    }
}

/// The CSV examples in docs/PROTOCOL.md are real writer output.
#[test]
fn protocol_doc_csv_examples_are_writer_output() {
    let doc_path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/PROTOCOL.md");
    let doc = std::fs::read_to_string(doc_path).expect("docs/PROTOCOL.md exists");
    let id = VehicleId::new("car-42").unwrap();

    let mut w = EstimateLogWriter::new(Vec::new()).unwrap();
    for e in golden::estimate_batch().estimates {
        w.write(&id, &e).unwrap();
    }
    let est = String::from_utf8(w.into_inner().unwrap()).unwrap();
    assert!(
        doc.contains(&format!("```csv\n{est}```")),
        "estimate example:\n{est}"
    );

    let mut w = SampleLogWriter::new(Vec::new(), true).unwrap();
    for (i, sample) in golden::sample_batch().samples.into_iter().take(2).enumerate() {
        let truth = Truth {
            yaw_rate: Some(0.1 * i as f64),
            beta: (i == 0).then_some(-1e-7),
            speed: None,
        };
        w.write(&SampleRecord {
            vehicle_id: id.clone(),
            sample,
            truth,
        })
        .unwrap();
    }
    let smp = String::from_utf8(w.into_inner().unwrap()).unwrap();
    assert!(
        doc.contains(&format!("```csv\n{smp}```")),
        "sample example:\n{smp}"
    );
}

/// The fast float text is Rust's `{:?}` byte for byte: on the edges of its
/// two forms, on powers of ten, subnormals and non-finite values, and on a
/// million random bit patterns and a million estimate-like magnitudes.
#[test]
fn float_text_is_exactly_rust_debug() {
    let mut values = vec![
        0.0,
        -0.0,
        1.0,
        -1.0,
        0.1,
        1e-4,
        1e-5,
        1e16,
        1e16f64.next_down(),
        1e15,
        1.5e-5,
        -2.5e-5,
        9.99e-5,
        1e-4f64.next_down(),
        1e-6,
        123456789.125,
        f64::MIN_POSITIVE,
        5e-324,
        f64::MAX,
        f64::MIN,
        f64::EPSILON,
        f64::NAN,
        -f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for e in -330..310 {
        let p = 10f64.powi(e);
        values.extend([p, -p, p.next_up(), p.next_down(), 1.5 * p, 3.0 * p]);
    }
    let mut k: u64 = 0x9e37_79b9_7f4a_7c15;
    for _ in 0..1_000_000 {
        k ^= k << 13;
        k ^= k >> 7;
        k ^= k << 17;
        values.push(f64::from_bits(k));
        // Magnitudes of states and covariances: 1e-12 … 1e4.
        let m = (k >> 11) as f64 / (1u64 << 53) as f64;
        values.push((m - 0.5) * 10f64.powi((k % 17) as i32 - 12));
    }
    for x in values {
        assert_eq!(format_f64(x), format!("{x:?}"), "{:#x}", x.to_bits());
    }
}

#[test]
fn micros_text_appends_without_allocating_a_string() {
    for us in [
        0,
        1,
        -1,
        10,
        999_999,
        1_000_000,
        -1_500_000,
        123_456_789,
        i64::MAX,
        i64::MIN,
    ] {
        let mut out = b"x".to_vec();
        push_micros(&mut out, us);
        assert_eq!(out, format!("x{}", micros_to_seconds(us)).into_bytes());
        // The decimal text, exactly: seconds, a point, 1–6 fractional digits.
        let sign = if us < 0 { "-" } else { "" };
        let (secs, frac) = (us.unsigned_abs() / 1_000_000, us.unsigned_abs() % 1_000_000);
        let frac = format!("{frac:06}");
        let frac = frac.trim_end_matches('0');
        let frac = if frac.is_empty() { "0" } else { frac };
        assert_eq!(micros_to_seconds(us), format!("{sign}{secs}.{frac}"));
    }
}
