//! `Genome` and `Module`: genomes as the command line makes, reads, writes and mutates them.
//!
//! * `Genome.random(controller, seed, index)` is genome `index` of
//!   `modbots genome random --controller C --seed S` (stream (seed, initial, index));
//! * `Genome.mutate(seed, individual)` is what `modbots genome mutate --seed S` prints for the
//!   file's genome number `individual` (from 0; stream (seed, mutation, generation, individual));
//! * the JSON is `docs/genome.md`'s, read and written by the same code.

use crate::errors::{genome_error, runtime, value};
use crate::settings::{PySettings, or_default};
use modbots_common::body::InitialBody;
use modbots_common::format::decode_documents;
use modbots_common::mutation::mutate;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{ControllerKind, Genome, MutationRates};
use modbots_worker::layout::Layout;
use pyo3::prelude::*;
use std::path::PathBuf;

/// A genome: a body of hinge modules in depth-first order and its controller.
#[pyclass(module = "modbots", name = "Genome", frozen, eq)]
#[derive(Clone, PartialEq)]
pub struct PyGenome {
    pub(crate) genome: Genome,
}

/// The slot names of a module's children, in order: top, +x, −x.
const SLOT_NAMES: [&str; 3] = ["top", "+x", "-x"];

pub(crate) fn controller_kind(name: &str) -> PyResult<ControllerKind> {
    name.parse::<ControllerKind>().map_err(value)
}

#[pymethods]
impl PyGenome {
    /// Genome `index` of `modbots genome random --controller CONTROLLER --seed SEED`: the
    /// paper's initial body distribution and random controller parameters, from the RNG stream
    /// (seed, initial, index).
    #[staticmethod]
    #[pyo3(signature = (controller, seed, index = 0))]
    fn random(controller: &str, seed: u64, index: u64) -> PyResult<PyGenome> {
        let kind = controller_kind(controller)?;
        let mut rng = Rng::new(seed, Stream::Initial { individual: index });
        Ok(PyGenome {
            genome: Genome::random(kind, &InitialBody::default(), &mut rng),
        })
    }

    /// Decodes and validates one JSON genome (`docs/genome.md`); raises `GenomeError` naming
    /// every problem's path.
    #[staticmethod]
    fn from_json(py: Python<'_>, text: &str) -> PyResult<PyGenome> {
        Genome::from_json(text)
            .map(|genome| PyGenome { genome })
            .map_err(|e| genome_error(py, &e, None))
    }

    /// The genome as one line of JSON, exactly as the command line writes it.
    fn to_json(&self) -> String {
        self.genome.to_json()
    }

    /// The controller type: "sine", "centralized", "decentralized" or "copy".
    #[getter]
    fn controller(&self) -> &'static str {
        self.genome.kind().name()
    }

    /// Number of modules in the genome (expressed or not).
    #[getter]
    fn module_count(&self) -> usize {
        self.genome.module_count()
    }

    /// Depth of the body tree (1 for a lone root).
    #[getter]
    fn depth(&self) -> usize {
        self.genome.shape().depth()
    }

    /// Number of controller parameters.
    #[getter]
    fn parameter_count(&self) -> usize {
        self.genome.parameter_count()
    }

    /// The body as a tree: the root `Module`, whose `children` are the modules in its three
    /// slots (top, +x, −x), or None for an empty slot.
    #[getter]
    fn body(&self, py: Python<'_>) -> PyResult<Py<PyBodyModule>> {
        Ok(self.modules(py)?.swap_remove(0))
    }

    /// Every module in depth-first pre-order (list position = the module's `index`), the same
    /// objects as the tree of `body`.
    fn modules(&self, py: Python<'_>) -> PyResult<Vec<Py<PyBodyModule>>> {
        let shape = self.genome.shape();
        let modules = shape.modules();
        let mut parent: Vec<Option<(usize, usize)>> = vec![None; modules.len()];
        for (i, m) in modules.iter().enumerate() {
            for (slot, c) in m.children.iter().enumerate() {
                if let Some(c) = *c {
                    parent[c] = Some((i, slot));
                }
            }
        }
        let mut depth = vec![0usize; modules.len()];
        for i in 0..modules.len() {
            depth[i] = parent[i].map_or(0, |(p, _)| depth[p] + 1);
        }
        // Children come after their parent in pre-order: build from the last module back.
        let mut built: Vec<Option<Py<PyBodyModule>>> = (0..modules.len()).map(|_| None).collect();
        for i in (0..modules.len()).rev() {
            let children = modules[i]
                .children
                .iter()
                .map(|c| c.map(|c| built[c].as_ref().expect("built").clone_ref(py)))
                .collect();
            built[i] = Some(Py::new(
                py,
                PyBodyModule {
                    index: i,
                    angle: modules[i].angle.degrees(),
                    parent: parent[i].map(|(p, _)| p),
                    slot: parent[i].map(|(_, s)| SLOT_NAMES[s]),
                    depth: depth[i],
                    children,
                },
            )?);
        }
        Ok(built.into_iter().map(|m| m.expect("built")).collect())
    }

    /// The DFS indices of the modules an evaluation expresses: those left after pruning the
    /// modules that would collide with the body at neutral pose (ascending, the root first).
    fn expressed(&self) -> Vec<usize> {
        let shape = self.genome.shape();
        modbots_worker::prune::expressed(&Layout::new(&shape))
            .into_iter()
            .enumerate()
            .filter_map(|(i, e)| e.then_some(i))
            .collect()
    }

    /// A mutated copy and what the mutation did: control mutation, then body mutation, exactly
    /// as `modbots genome mutate --seed SEED` does to the file's genome number `individual`
    /// (stream (seed, mutation, generation, individual); the command line's generation is 0).
    /// Rates left out take the paper's preset for the genome's controller.
    #[pyo3(signature = (seed, individual = 0, generation = 0, body_rate = None, control_rate = None, sigma = None))]
    #[allow(clippy::too_many_arguments)]
    fn mutate(
        &self,
        py: Python<'_>,
        seed: u64,
        individual: u64,
        generation: u64,
        body_rate: Option<f64>,
        control_rate: Option<f64>,
        sigma: Option<f64>,
    ) -> PyResult<(PyGenome, Py<PyAny>)> {
        let preset = MutationRates::paper(self.genome.kind());
        let rates = MutationRates {
            body: body_rate.unwrap_or(preset.body),
            control: control_rate.unwrap_or(preset.control),
            sigma: sigma.unwrap_or(preset.sigma),
        };
        rates.check().map_err(value)?;
        let mut genome = self.genome.clone();
        let stream = Stream::Mutation {
            generation,
            individual,
        };
        let log = mutate(&mut genome, &rates, &mut Rng::new(seed, stream));
        let log = serde_json::to_string(&log).map_err(|e| runtime(e.into()))?;
        let log = py.import("json")?.call_method1("loads", (log,))?.unbind();
        Ok((PyGenome { genome }, log))
    }

    /// The body tree as an SVG diagram (expressed modules filled, pruned ones outlined), as
    /// `modbots replay --svg` draws it.
    #[pyo3(signature = (title = None))]
    fn to_svg(&self, title: Option<String>) -> String {
        let shape = self.genome.shape();
        let expressed = modbots_worker::prune::expressed(&Layout::new(&shape));
        let title = title.unwrap_or_else(|| {
            format!(
                "{} genome: {} of {} modules expressed",
                self.genome.kind(),
                expressed.iter().filter(|&&e| e).count(),
                shape.len()
            )
        });
        modbots_master::viz::body_diagram(&shape, &expressed, &title)
    }

    /// The expressed body at neutral pose as MJCF for MuJoCo (`modbots genome export --mjcf`;
    /// the time step and speed cap come from `settings`).
    #[pyo3(signature = (settings = None))]
    fn to_mjcf(&self, settings: Option<&PySettings>) -> String {
        modbots_worker::export::mjcf(&self.genome, &or_default(settings))
    }

    /// The expressed body at neutral pose as URDF (`modbots genome export --urdf`).
    #[pyo3(signature = (settings = None))]
    fn to_urdf(&self, settings: Option<&PySettings>) -> String {
        modbots_worker::export::urdf(&self.genome, &or_default(settings))
    }

    fn __repr__(&self) -> String {
        format!(
            "<modbots.Genome {}: {} modules, depth {}, {} parameters>",
            self.genome.kind(),
            self.genome.module_count(),
            self.genome.shape().depth(),
            self.genome.parameter_count()
        )
    }

    /// Pickling and copying go through the JSON, which is exact.
    fn __reduce__(slf: &Bound<'_, Self>) -> PyResult<(Py<PyAny>, (String,))> {
        let py = slf.py();
        let from_json = py.get_type::<PyGenome>().getattr("from_json")?.unbind();
        Ok((from_json, (slf.get().genome.to_json(),)))
    }
}

/// One module of a body tree.
#[pyclass(module = "modbots", name = "Module", frozen)]
pub struct PyBodyModule {
    /// DFS index (position in `Genome.modules()` and in the JSON's module list).
    #[pyo3(get)]
    index: usize,
    /// Rotation about the module's long axis, degrees: 0, 90, 180 or 270.
    #[pyo3(get)]
    angle: u16,
    /// The parent's DFS index (None for the root).
    #[pyo3(get)]
    parent: Option<usize>,
    /// The parent's slot this module sits in: "top", "+x" or "-x" (None for the root).
    #[pyo3(get)]
    slot: Option<&'static str>,
    /// Distance from the root (0 for the root).
    #[pyo3(get)]
    depth: usize,
    children: Vec<Option<Py<PyBodyModule>>>,
}

#[pymethods]
impl PyBodyModule {
    /// The modules in the slots top, +x and −x, None where a slot is empty.
    #[getter]
    fn children(&self, py: Python<'_>) -> Vec<Option<Py<PyBodyModule>>> {
        self.children
            .iter()
            .map(|c| c.as_ref().map(|c| c.clone_ref(py)))
            .collect()
    }

    fn __repr__(&self) -> String {
        let slots: Vec<String> = self
            .children
            .iter()
            .map(|c| c.as_ref().map_or("-".into(), |c| c.get().index.to_string()))
            .collect();
        format!(
            "<modbots.Module {} angle {} children [{}]>",
            self.index,
            self.angle,
            slots.join(", ")
        )
    }
}

/// Every genome of a file: one JSON document, several, or JSON lines, as the command line
/// reads them. Raises `GenomeError` for the first genome that does not validate (its number in
/// `genome`, every problem in `errors`), `OSError` for a file that cannot be read.
#[pyfunction]
pub fn read_genomes(py: Python<'_>, path: PathBuf) -> PyResult<Vec<PyGenome>> {
    let text = std::fs::read_to_string(&path)?;
    let docs = decode_documents(&text);
    if docs.is_empty() {
        return Err(value(format!("{}: no genome in the file", path.display())));
    }
    let many = docs.len() > 1;
    docs.into_iter()
        .enumerate()
        .map(|(k, doc)| {
            doc.map(|genome| PyGenome { genome })
                .map_err(|e| genome_error(py, &e, many.then_some(k + 1)))
        })
        .collect()
}

/// Writes genomes as JSON lines (what `modbots genome random` prints, and every command reads).
#[pyfunction]
pub fn write_genomes(path: PathBuf, genomes: &Bound<'_, PyAny>) -> PyResult<()> {
    let mut text = String::new();
    for g in genomes_of(genomes)? {
        text.push_str(&g.to_json());
        text.push('\n');
    }
    std::fs::write(&path, text)?;
    Ok(())
}

/// The genomes of a Python iterable, cloned out of their objects (so that the GIL can go);
/// an item that is not a `Genome` is a `ValueError` naming its position.
pub(crate) fn genomes_of(genomes: &Bound<'_, PyAny>) -> PyResult<Vec<Genome>> {
    let mut out = Vec::new();
    for (k, g) in genomes.try_iter()?.enumerate() {
        let g = g?;
        let g = g
            .cast::<PyGenome>()
            .map_err(|_| value(format!("genomes[{k}] is not a modbots.Genome")))?;
        out.push(g.get().genome.clone());
    }
    Ok(out)
}
