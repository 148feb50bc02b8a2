//! `Client`: the `Experiments` service of `modbots serve` from Python (submit, list, watch,
//! cancel, results), through the master's own client ([`modbots_master::service::client`]),
//! so that it speaks to the service exactly as `modbots submit` and `modbots watch` do,
//! including `watch`'s resumption of a broken stream.
//!
//! Calls block without the GIL on a runtime of the client's own; Ctrl-C interrupts any of them
//! (`KeyboardInterrupt`). A refused call raises `ServiceError` with the gRPC code's name in
//! `code`; an unreachable service raises `ConnectionError`.

use crate::errors::{config_text, value};
use crate::genome::PyGenome;
use crate::signals::{Progress, run_interruptible};
use modbots_common::Genome;
use modbots_master::service::client::{
    Follow, ResultsView, ServiceClient, WatchEvent, default_request_id,
};
use modbots_master::stop::Stop;
use modbots_proto::auth::Token;
use pyo3::exceptions::{PyConnectionError, PyRuntimeError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Arc;
use tokio::sync::Mutex;

pyo3::create_exception!(
    modbots,
    ServiceError,
    PyRuntimeError,
    "The service refused a call. `code` is the gRPC status code's name (e.g. 'NotFound', \
     'InvalidArgument', 'Unauthenticated'); the message is the service's."
);

/// The Python exception for a failed call.
fn call_error(py: Python<'_>, e: anyhow::Error) -> PyErr {
    match e.downcast_ref::<tonic::Status>() {
        Some(status) => {
            let err = ServiceError::new_err(format!(
                "the service refused: {} ({:?})",
                status.message(),
                status.code()
            ));
            if let Err(e) = err
                .value(py)
                .setattr("code", format!("{:?}", status.code()))
            {
                return e;
            }
            err
        }
        None => PyConnectionError::new_err(format!("{e:#}")),
    }
}

/// A value serialized by the master (its views) as a Python object, through JSON: the same
/// fields and names as the command line's JSON output.
fn to_python<'py>(py: Python<'py>, v: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let json = serde_json::to_string(v).expect("views serialize");
    py.import("json")?.call_method1("loads", (json,))
}

/// A connection to `modbots serve`.
#[pyclass(module = "modbots", name = "Client", frozen)]
pub struct PyClient {
    runtime: Arc<tokio::runtime::Runtime>,
    client: Mutex<ServiceClient>,
    server: Option<String>,
    token: Option<Token>,
}

impl PyClient {
    /// Runs `f` on the client's runtime without the GIL; Ctrl-C abandons it.
    fn call<T: Send>(
        &self,
        py: Python<'_>,
        f: impl AsyncFnOnce(&mut ServiceClient) -> anyhow::Result<T> + Send,
    ) -> PyResult<T> {
        block(py, &self.runtime, || async {
            let mut client = self.client.lock().await;
            f(&mut client).await
        })
    }
}

/// Runs the future that `make` makes to its end on `runtime` without the GIL, unless Ctrl-C
/// (or another signal handler's exception) comes first: then the future is dropped and the
/// exception raised. The future is made on the thread that runs it, so it need not be `Send`.
fn block<T: Send, F: Future<Output = anyhow::Result<T>>>(
    py: Python<'_>,
    runtime: &tokio::runtime::Runtime,
    make: impl FnOnce() -> F + Send,
) -> PyResult<T> {
    let stop = Stop::new();
    let outcome = run_interruptible(
        py,
        |_: &Progress<_, ()>| {
            let future = make();
            runtime.block_on(async {
                tokio::select! {
                    r = future => Some(r),
                    () = stop.stopped() => None,
                }
            })
        },
        || stop.request(),
        |_, ()| Ok(()),
    )?;
    match outcome {
        Some(r) => r.map_err(|e| call_error(py, e)),
        // Only a raised signal handler stops it, and that error was returned above.
        None => Err(PyRuntimeError::new_err("the call was interrupted")),
    }
}

#[pymethods]
impl PyClient {
    /// Connects to the service at `server` ("host:port"; default: `MODBOTS_SERVER`, else
    /// 127.0.0.1:50051), presenting `token` (default: `MODBOTS_TOKEN`, if set) on every call.
    #[new]
    #[pyo3(signature = (server = None, token = None))]
    fn new(py: Python<'_>, server: Option<String>, token: Option<&str>) -> PyResult<PyClient> {
        let token = match token {
            Some(t) => Some(Token::new(t).map_err(|e| value(format!("token: {e}")))?),
            None => Token::load(None).map_err(value)?,
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(|e| PyRuntimeError::new_err(format!("cannot start a runtime: {e}")))?;
        let client = block(py, &runtime, || async {
            ServiceClient::connect(server.as_deref(), token.as_ref()).await
        })?;
        Ok(PyClient {
            runtime: Arc::new(runtime),
            client: Mutex::new(client),
            server,
            token,
        })
    }

    /// Submits an experiment: `config` is its TOML (text, or a path to the file), as
    /// `modbots submit` takes it. Without `request_id`, the id is a hash of the config and the
    /// name, so submitting the same again returns the same experiment. Returns (id, created).
    #[pyo3(signature = (config, name = "", request_id = None, weight = 1))]
    fn submit(
        &self,
        py: Python<'_>,
        config: &Bound<'_, PyAny>,
        name: &str,
        request_id: Option<String>,
        weight: u32,
    ) -> PyResult<(String, bool)> {
        let (text, _) = config_text(config)?;
        let request_id = request_id.unwrap_or_else(|| default_request_id(&text, name));
        let name = name.to_string();
        self.call(py, async move |c| {
            Ok(c.submit(request_id, name, text, weight).await?)
        })
    }

    /// Every experiment's status, as `modbots list --json` prints them.
    fn list<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let list = self.call(py, async |c| Ok(c.list().await?))?;
        to_python(py, &list)
    }

    /// Cancels an experiment; returns its status.
    fn cancel<'py>(&self, py: Python<'py>, id: String) -> PyResult<Bound<'py, PyAny>> {
        let status = self.call(py, async move |c| Ok(c.cancel(id).await?))?;
        to_python(py, &status)
    }

    /// Every committed generation's statistics, as `modbots results` prints them.
    fn results<'py>(&self, py: Python<'py>, id: String) -> PyResult<Bound<'py, PyAny>> {
        let r = self.call(py, async move |c| {
            Ok(c.results(id, None, None, false).await?)
        })?;
        match r {
            ResultsView::Generations(g) => to_python(py, &g),
            ResultsView::Individual(_) => Err(PyRuntimeError::new_err(
                "the service answered an individual to a request for generations",
            )),
        }
    }

    /// One stored individual (default: of the last generation); its `genome` is a `Genome`.
    #[pyo3(signature = (id, index, generation = None))]
    fn individual<'py>(
        &self,
        py: Python<'py>,
        id: String,
        index: u32,
        generation: Option<u64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.stored(py, id, generation, Some(index), false)
    }

    /// The best individual of `generation`, or the best so far (default); its `genome` is a
    /// `Genome`.
    #[pyo3(signature = (id, generation = None))]
    fn best<'py>(
        &self,
        py: Python<'py>,
        id: String,
        generation: Option<u64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.stored(py, id, generation, None, true)
    }

    /// Follows an experiment: an iterator over its events, each a dict whose "event" is
    /// "status" (its status, first and on every change of state) or "generation" (a committed
    /// generation's statistics), ending after a final state. A broken stream is resumed from
    /// the next generation, as `modbots watch` does.
    #[pyo3(signature = (id, from_generation = 0))]
    fn watch(&self, id: String, from_generation: u64) -> PyWatch {
        PyWatch {
            runtime: self.runtime.clone(),
            follow: Mutex::new(Follow::new(
                self.server.clone(),
                self.token.clone(),
                id,
                from_generation,
            )),
        }
    }
}

impl PyClient {
    fn stored<'py>(
        &self,
        py: Python<'py>,
        id: String,
        generation: Option<u64>,
        individual: Option<u32>,
        best: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let r = self.call(py, async move |c| {
            Ok(c.results(id, generation, individual, best).await?)
        })?;
        let ResultsView::Individual(i) = r else {
            return Err(PyRuntimeError::new_err(
                "the service answered generations to a request for an individual",
            ));
        };
        let genome = Genome::from_json(&i.genome_json)
            .map_err(|e| crate::errors::genome_error(py, &e, None))?;
        let d = to_python(py, &*i)?;
        d.set_item("genome", PyGenome { genome })?;
        Ok(d)
    }
}

/// The iterator of `Client.watch`.
#[pyclass(module = "modbots", name = "Watch", frozen)]
pub struct PyWatch {
    runtime: Arc<tokio::runtime::Runtime>,
    follow: Mutex<Follow>,
}

#[pymethods]
impl PyWatch {
    fn __iter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    fn __next__<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let event = block(py, &self.runtime, || async {
            let mut follow = self.follow.lock().await;
            follow.next().await
        })?;
        let Some(event) = event else {
            return Ok(None);
        };
        let (kind, d) = match event {
            WatchEvent::Status(s) => ("status", to_python(py, &s)?),
            WatchEvent::Generation(g) => ("generation", to_python(py, &g)?),
        };
        let d = d.cast_into::<PyDict>()?;
        d.set_item("event", kind)?;
        Ok(Some(d.into_any()))
    }
}
