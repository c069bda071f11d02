//! `sideslip_batch.sideslip_native`: the batch engine of `sideslip batch`
//! as a Python extension module on Arrow data (SPEC §7).
//!
//! A sample table comes in through the Arrow C stream interface (any object
//! with `__arrow_c_stream__`: a pyarrow `Table` or `RecordBatchReader`, a
//! polars or DuckDB result), without a copy of its columns; it runs through
//! [`sideslip_batch::arrow::run_batches`], the command's reader, sort and
//! engine, with the interpreter released; the estimate log goes back as an
//! object with `__arrow_c_stream__` that `pyarrow.table()` takes. The
//! Python package `sideslip_batch` (python/py/) wraps it with the argument
//! handling and docstrings; this module is its private half.

use std::ffi::CStr;

use arrow_array::ffi_stream::{FFI_ArrowArrayStream, RecordBatchStreamReader};
use arrow_array::{RecordBatch, RecordBatchIterator, RecordBatchReader};
use arrow_schema::ArrowError;
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyCapsule, PyDict, PyList};
use sideslip_batch::arrow::{run_batches, ArrowOptions, ArrowOutput};
use sideslip_convert::config_file;
use sideslip_estimator::identify::IdentifyConfig;
use sideslip_estimator::smoother::SmootherMethod;
use sideslip_estimator::tune::TuneConfig;
use sideslip_estimator::TrackerConfig;
use sideslip_proto::parquetlog::estimate_schema;
use sideslip_proto::partition::Partition;

/// The capsule name of the Arrow C stream interface.
const STREAM_CAPSULE: &CStr = c"arrow_array_stream";

create_exception!(
    sideslip_native,
    BatchError,
    PyValueError,
    "The batch engine refused the input or the options; the message is the engine's."
);

/// Builds the run's options (the flags of `sideslip batch`), failing with
/// the command's messages.
#[allow(clippy::too_many_arguments)]
fn run_args(
    config: Option<&str>,
    config_json: bool,
    filter: Option<&str>,
    smooth: Option<&str>,
    identify: bool,
    fit_yaw_inertia: bool,
    tune: bool,
    partition: (u64, u64),
    jobs: Option<usize>,
) -> Result<ArrowOptions, String> {
    let mut tracker = match config {
        Some(text) => config_file::tracker_config(&config_file::parse(text, config_json)?)?,
        None => TrackerConfig::default(),
    };
    if let Some(kind) = filter {
        tracker.filter.kind = kind.parse().map_err(|e| format!("filter: {e}"))?;
    }
    let smooth = match smooth {
        None => None,
        Some("rts") => Some(SmootherMethod::Rts),
        Some("gauss-newton") => Some(SmootherMethod::gauss_newton()),
        Some(other) => return Err(format!("smooth={other:?}: use \"rts\" or \"gauss-newton\"")),
    };
    if tune && !identify {
        return Err("tune needs identify: the noise is fitted after the stiffnesses".into());
    }
    let (index, count) = partition;
    if count == 0 || index >= count {
        return Err(format!("partition ({index}, {count}): need 0 <= index < count"));
    }
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    Ok(ArrowOptions {
        tracker,
        smooth,
        identify: identify.then(|| IdentifyConfig {
            fit_yaw_inertia,
            ..IdentifyConfig::default()
        }),
        tune: tune.then(TuneConfig::default),
        partition: Partition { index, count },
        jobs,
    })
}

/// Takes the Arrow C stream of `data` (an object with `__arrow_c_stream__`).
fn import_stream(data: &Bound<'_, PyAny>) -> PyResult<RecordBatchStreamReader> {
    if !data.hasattr("__arrow_c_stream__")? {
        return Err(BatchError::new_err(format!(
            "expected Arrow data (an object with __arrow_c_stream__, such as a pyarrow Table), got {}",
            data.get_type().name()?
        )));
    }
    let capsule = data.call_method0("__arrow_c_stream__")?;
    let capsule = capsule.cast::<PyCapsule>()?;
    let pointer = capsule.pointer_checked(Some(STREAM_CAPSULE))?;
    // SAFETY: the capsule of the Arrow C stream interface holds a valid,
    // aligned, initialised `ArrowArrayStream`; `from_raw` moves it out and
    // leaves a released one behind, which the capsule's destructor ignores.
    let stream = unsafe { FFI_ArrowArrayStream::from_raw(pointer.as_ptr().cast()) };
    RecordBatchStreamReader::try_new(stream).map_err(|e| BatchError::new_err(e.to_string()))
}

/// An estimate log (or any record batches) handed to Python once through
/// the Arrow C stream interface: `pyarrow.table(stream)`.
#[pyclass(module = "sideslip_batch.sideslip_native")]
struct BatchStream {
    schema: arrow_schema::SchemaRef,
    batches: Option<Vec<RecordBatch>>,
}

#[pymethods]
impl BatchStream {
    /// The Arrow PyCapsule interface: a capsule holding an
    /// `ArrowArrayStream` of the batches (once; the schema cannot be
    /// changed on request).
    #[pyo3(signature = (requested_schema=None))]
    fn __arrow_c_stream__<'py>(
        &mut self,
        py: Python<'py>,
        requested_schema: Option<Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyCapsule>> {
        let _ = requested_schema;
        let batches = self
            .batches
            .take()
            .ok_or_else(|| BatchError::new_err("this stream of estimates was read already"))?;
        let reader: Box<dyn RecordBatchReader + Send> = Box::new(RecordBatchIterator::new(
            batches.into_iter().map(Ok::<_, ArrowError>),
            self.schema.clone(),
        ));
        PyCapsule::new_with_value(py, FFI_ArrowArrayStream::new(reader), STREAM_CAPSULE)
    }
}

/// The summary of a run as a dict, with the estimates under `"estimates"`.
fn summary<'py>(py: Python<'py>, out: ArrowOutput) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let ArrowOutput {
        estimates,
        rows,
        samples,
        estimated,
        rejections,
        method,
        engine,
        identification,
        tuning,
        configs,
        identify_report,
    } = out;
    d.set_item(
        "estimates",
        BatchStream {
            schema: estimate_schema(),
            batches: Some(estimates),
        },
    )?;
    d.set_item("rows", rows)?;
    d.set_item("samples", samples)?;
    d.set_item("estimated", estimated)?;
    d.set_item("vehicles", engine.vehicles)?;
    d.set_item("method", method.map(|m| format!("{m:?}")))?;
    let rejected = PyDict::new(py);
    let examples = PyList::empty(py);
    for (reason, r) in &rejections.by_reason {
        rejected.set_item(*reason, r.count)?;
        for (origin, message) in &r.examples {
            examples.append((*reason, origin.line, message))?;
        }
    }
    d.set_item("rejected", rejected)?;
    d.set_item("rejected_examples", examples)?;
    d.set_item("identification", identification)?;
    d.set_item("tuning", tuning)?;
    let config_texts = PyDict::new(py);
    for (vehicle, text) in configs {
        config_texts.set_item(vehicle, text)?;
    }
    d.set_item("configs", config_texts)?;
    if let Some(report) = identify_report {
        let failed = PyDict::new(py);
        for (status, n) in &report.failed {
            failed.set_item(*status, *n)?;
        }
        d.set_item("not_identified", failed)?;
    }
    Ok(d)
}

/// Runs the batch engine on the sample table `data` (see the Python
/// package's `estimate` for the arguments) and returns its summary dict,
/// the estimate log under `"estimates"`.
#[pyfunction]
#[pyo3(signature = (
    data, *, config=None, config_json=false, filter=None, smooth=None, identify=false,
    fit_yaw_inertia=false, tune=false, partition=(0, 1), jobs=None
))]
#[allow(clippy::too_many_arguments)]
fn run<'py>(
    py: Python<'py>,
    data: &Bound<'py, PyAny>,
    config: Option<String>,
    config_json: bool,
    filter: Option<String>,
    smooth: Option<String>,
    identify: bool,
    fit_yaw_inertia: bool,
    tune: bool,
    partition: (u64, u64),
    jobs: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let options = run_args(
        config.as_deref(),
        config_json,
        filter.as_deref(),
        smooth.as_deref(),
        identify,
        fit_yaw_inertia,
        tune,
        partition,
        jobs,
    )
    .map_err(BatchError::new_err)?;
    let reader = import_stream(data)?;
    let schema = reader.schema();
    let out = py
        .detach(move || run_batches(&schema, Box::new(reader), &options))
        .map_err(BatchError::new_err)?;
    summary(py, out)
}

/// The module.
#[pymodule]
fn sideslip_native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add("BatchError", m.py().get_type::<BatchError>())?;
    let columns: Vec<String> = estimate_schema()
        .fields()
        .iter()
        .map(|f| f.name().clone())
        .collect();
    m.add("ESTIMATE_COLUMNS", columns)?;
    Ok(())
}
