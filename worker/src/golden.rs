//! Golden evaluations: the committed record (`worker/tests/golden/evaluations.json`) of what this
//! model returns for a fixed set of genomes, made under one [`MODEL_VERSION`]. The records of
//! earlier versions are kept beside it (`evaluations-v1.json`) and checked too: this build
//! simulates every earlier version ([`crate::model::Solver::of`]), so it must still give their
//! results bit for bit.
//!
//! The set covers every controller, failed, early-stopped, heavily pruned and 50-module bodies,
//! under every evaluation preset. Its genomes are built without simulation, so the same recipe
//! gives the same genomes under any model. The test `worker/tests/golden_evaluations.rs` checks
//! the record in a debug build, and the tests crate checks it with a release binary
//! (`modbots-worker golden --check`), so results are bit-identical in both.
//!
//! `modbots-worker golden --write FILE` regenerates the record, and refuses to write results that
//! differ from the recorded ones under an unchanged model version: a result that moves needs a
//! new model version (`docs/architecture.md`).

use crate::episode::evaluate_variant;
use crate::layout::Layout;
use crate::model::Variant;
use crate::prune;
use modbots_common::body::{Angle, Body, MAX_MODULES, SLOTS, TreeNode};
use modbots_common::controller::neat_genome::{Activation, Network};
use modbots_common::rng::{Rng, Stream};
use modbots_common::settings::EvalPreset;
use modbots_common::{
    ControllerKind, EvalSettings, Evaluation, Genome, MODEL_VERSION, ModelVersion,
};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The seed of the golden genomes' streams (apart from any experiment's).
const SEED: u64 = 20_221_001;

/// The record as committed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Golden {
    /// The model version the results were made under.
    pub model_version: u32,
    /// How the file was made.
    pub note: String,
    /// One row per (genome, settings).
    pub cases: Vec<Case>,
}

/// One evaluation of the record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Case {
    /// The controller.
    pub controller: String,
    /// Which genome of the recipe (see [`genomes`]).
    pub genome: String,
    /// FNV-1a 64 of the genome's JSON, so a changed genome is told apart from a changed result.
    pub genome_hash: String,
    /// The genome's module count.
    pub genome_modules: usize,
    /// The settings (a preset's name, or a named variant).
    pub settings: String,
    /// `ok` or `failed`.
    pub status: String,
    /// Why it failed.
    pub reason: Option<String>,
    /// The fitness, for reading.
    pub fitness: Option<f64>,
    /// The fitness's bits (hexadecimal), what is compared.
    pub fitness_bits: Option<String>,
    /// DFS indices of the expressed modules.
    pub expressed: Vec<usize>,
    /// Whether the early-stop rule ended the episode.
    pub early_stopped: bool,
    /// The stop time's bits (hexadecimal).
    pub stop_time_bits: String,
    /// The stop time, for reading.
    pub stop_time: f64,
}

fn fnv(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in text.as_bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// A genome whose controller outputs 0 at every call (zero sine amplitudes and offsets; zero
/// weights and biases, tanh everywhere): the robot only settles, so the early-stop rule ends it.
fn still(mut genome: Genome) -> Genome {
    fn quiet(n: &mut Network) {
        for node in &mut n.nodes {
            node.bias = 0.0;
            node.activation = Activation::Tanh;
        }
        for c in &mut n.connections {
            c.weight = 0.0;
        }
    }
    match &mut genome {
        Genome::Sine { body } => {
            for p in body.locals_mut() {
                p.amplitude = 0.0;
                p.offset = 0.0;
            }
        }
        Genome::Decentralized { body } => body.locals_mut().for_each(quiet),
        Genome::Copy { clones, .. } => clones.iter_mut().for_each(quiet),
        Genome::Centralized { network, .. } => quiet(network),
    }
    genome
}

/// A body of exactly [`MAX_MODULES`] modules, filled breadth first (every slot of a module
/// before the next level), angles cycling through 0°, 90°, 180°, 270°.
fn fifty_modules() -> Body<()> {
    fn grow(level: usize, budget: &mut usize, k: &mut u16) -> TreeNode<()> {
        let angle = Angle::from_degrees(90 * (*k % 4)).expect("a multiple of 90");
        *k += 1;
        let mut node = TreeNode::leaf(angle, ());
        if level > 0 {
            for slot in 0..SLOTS {
                if *budget == 0 {
                    break;
                }
                *budget -= 1;
                node.children[slot] = Some(Box::new(grow(level - 1, budget, k)));
            }
        }
        node
    }
    // Depth 4 under the root holds 1 + 3 + 9 + 27 + 81 modules; the budget stops at 50.
    let mut budget = MAX_MODULES - 1;
    let body = Body::from_tree(grow(4, &mut budget, &mut 0));
    assert_eq!(body.len(), MAX_MODULES);
    body
}

/// The first initial body of the golden seed whose pruning removes at least half of its
/// modules (at least 8 of them).
fn heavily_pruned() -> Body<()> {
    for i in 0..1_000_000 {
        let g = Genome::random(
            ControllerKind::Sine,
            &Default::default(),
            &mut Rng::new(SEED, Stream::Initial { individual: i }),
        );
        let shape = g.shape();
        let n = shape.len();
        let expressed = prune::expressed(&Layout::new(&shape))
            .iter()
            .filter(|&&e| e)
            .count();
        if n >= 8 && 2 * expressed <= n {
            return shape;
        }
    }
    panic!("no heavily pruned initial body in a million draws")
}

/// The golden genomes of one controller, each with its name.
pub fn genomes(kind: ControllerKind) -> Vec<(String, Genome)> {
    let controllers = |body: Body<()>, stream: u64| {
        Genome::with_random_controllers(
            kind,
            body,
            &mut Rng::new(
                SEED,
                Stream::Mutation {
                    generation: 0,
                    individual: stream,
                },
            ),
        )
    };
    let initial = |i: u64| {
        Genome::random(
            kind,
            &Default::default(),
            &mut Rng::new(SEED, Stream::Initial { individual: i }),
        )
    };
    let mut out: Vec<(String, Genome)> = (0..3)
        .map(|i| (format!("initial {i}"), initial(i)))
        .collect();
    out.push(("initial 0, still".into(), still(initial(0))));
    out.push(("heavily pruned".into(), controllers(heavily_pruned(), 1)));
    out.push(("50 modules".into(), controllers(fifty_modules(), 2)));
    out
}

/// The evaluation presets, each with its name: every genome of the record is evaluated under
/// each.
pub fn presets() -> Vec<(String, EvalSettings)> {
    EvalPreset::ALL
        .iter()
        .map(|&p| (p.name().to_string(), EvalSettings::preset(p)))
        .collect()
}

/// The paper's settings with a health limit that a falling robot breaks, so that failed
/// evaluations are covered: the first genome of each controller is evaluated under them too.
pub fn failing() -> (String, EvalSettings) {
    (
        "paper, max_body_speed 1".into(),
        EvalSettings {
            max_body_speed: 1.0,
            ..EvalSettings::default()
        },
    )
}

fn case(kind: ControllerKind, genome: &str, g: &Genome, settings: &str, e: &Evaluation) -> Case {
    let Evaluation {
        status,
        fitness,
        expressed,
        genome_modules,
        early_stopped,
        stop_time,
        sim_steps: _,
    } = e;
    Case {
        controller: kind.name().into(),
        genome: genome.into(),
        genome_hash: fnv(&g.to_json()),
        genome_modules: *genome_modules,
        settings: settings.into(),
        status: status.name().into(),
        reason: status.reason().map(str::to_string),
        fitness: *fitness,
        fitness_bits: fitness.map(|f| format!("{:016x}", f.to_bits())),
        expressed: expressed.clone(),
        early_stopped: *early_stopped,
        stop_time_bits: format!("{:016x}", stop_time.to_bits()),
        stop_time: *stop_time,
    }
}

/// Evaluates the whole record with this build under `version`, on `threads` threads; `None`
/// if this build does not simulate that version.
pub fn evaluate_all(threads: usize, version: ModelVersion) -> Option<Golden> {
    let variant = Variant::of_model(version)?;
    let mut work = Vec::new();
    for kind in ControllerKind::ALL {
        for (i, (name, genome)) in genomes(kind).into_iter().enumerate() {
            let first = (i == 0).then(failing);
            for (settings_name, settings) in presets().into_iter().chain(first) {
                work.push((kind, name.clone(), genome.clone(), settings_name, settings));
            }
        }
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut done: Vec<(usize, Case)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.max(1))
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some((kind, name, genome, settings_name, settings)) = work.get(i)
                        else {
                            return out;
                        };
                        let e = evaluate_variant(genome, settings, variant);
                        out.push((i, case(*kind, name, genome, settings_name, &e)));
                    }
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a golden evaluation thread"))
            .collect()
    });
    done.sort_by_key(|(i, _)| *i);
    Some(Golden {
        model_version: version.0,
        note: "Written by `modbots-worker golden --write`; checked by worker/tests/golden_evaluations.rs (debug) and the tests crate (release). Regenerate only with a new MODEL_VERSION.".into(),
        cases: done.into_iter().map(|(_, c)| c).collect(),
    })
}

/// What differs between two records, case by case (empty: identical).
pub fn differences(recorded: &Golden, now: &Golden) -> Vec<String> {
    let mut out = Vec::new();
    if recorded.model_version != now.model_version {
        out.push(format!(
            "recorded under model version {}, this build is model version {}",
            recorded.model_version, now.model_version
        ));
    }
    if recorded.cases.len() != now.cases.len() {
        out.push(format!(
            "{} cases recorded, {} now",
            recorded.cases.len(),
            now.cases.len()
        ));
    }
    for (a, b) in recorded.cases.iter().zip(&now.cases) {
        if a != b {
            let what = if a.genome_hash != b.genome_hash {
                "the genome itself differs (see common's golden genomes)".to_string()
            } else {
                format!(
                    "recorded {} fitness {:?} ({:?}) expressed {:?} stop {} early {}, now {} fitness {:?} ({:?}) expressed {:?} stop {} early {}",
                    a.status,
                    a.fitness,
                    a.fitness_bits,
                    a.expressed,
                    a.stop_time,
                    a.early_stopped,
                    b.status,
                    b.fitness,
                    b.fitness_bits,
                    b.expressed,
                    b.stop_time,
                    b.early_stopped
                )
            };
            out.push(format!(
                "{} {}, {}: {what}",
                a.controller, a.genome, a.settings
            ));
        }
    }
    out
}

/// Reads a record.
pub fn read(path: &Path) -> Result<Golden, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Checks this build against the record at `path`, under the model version it was made
/// under; the error lists every difference. Gives the number of cases and that version.
pub fn check(path: &Path, threads: usize) -> Result<(usize, ModelVersion), String> {
    let recorded = read(path)?;
    let version = ModelVersion(recorded.model_version);
    let now = evaluate_all(threads, version).ok_or_else(|| {
        format!(
            "{} was made under {version}, which this build (model version {MODEL_VERSION}) does not simulate",
            path.display()
        )
    })?;
    let diff = differences(&recorded, &now);
    if diff.is_empty() {
        Ok((now.cases.len(), version))
    } else {
        Err(format!(
            "this build's evaluations differ from {}:\n  {}",
            path.display(),
            diff.join("\n  ")
        ))
    }
}

/// Writes the record to `path`, unless that would change the results recorded there under the
/// same model version (then nothing is written and the error says to bump the version).
pub fn write(path: &Path, threads: usize) -> Result<String, String> {
    let now =
        evaluate_all(threads, ModelVersion::CURRENT).expect("a build simulates its own model");
    if path.exists() {
        let recorded = read(path)?;
        if recorded.model_version > MODEL_VERSION {
            return Err(format!(
                "{} was made under model version {}, newer than this build's {MODEL_VERSION}; nothing written",
                path.display(),
                recorded.model_version
            ));
        }
        if recorded.model_version == MODEL_VERSION {
            let diff = differences(&recorded, &now);
            if diff.is_empty() {
                return Ok(format!(
                    "{}: {} cases, identical under model version {MODEL_VERSION}; unchanged",
                    path.display(),
                    now.cases.len()
                ));
            }
            return Err(format!(
                "results differ from {} under the same model version {MODEL_VERSION}; a change that moves a result needs a new model version (bump MODEL_VERSION in common/src/model.rs, see docs/architecture.md). Nothing written. Differences:\n  {}",
                path.display(),
                diff.join("\n  ")
            ));
        }
    }
    let text = serde_json::to_string_pretty(&now).expect("the record serializes") + "\n";
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(format!(
        "{}: {} cases written under model version {MODEL_VERSION}",
        path.display(),
        now.cases.len()
    ))
}

/// What the record must cover; each missing kind is named.
pub fn coverage(golden: &Golden) -> Vec<String> {
    let mut missing = Vec::new();
    for kind in ControllerKind::ALL {
        let of: Vec<&Case> = golden
            .cases
            .iter()
            .filter(|c| c.controller == kind.name())
            .collect();
        let checks: [(&str, bool); 4] = [
            (
                "a failed evaluation",
                of.iter().any(|c| c.status == "failed"),
            ),
            (
                "an early-stopped evaluation",
                of.iter().any(|c| c.status == "ok" && c.early_stopped),
            ),
            (
                "a heavily pruned body",
                of.iter()
                    .any(|c| c.genome_modules >= 8 && 2 * c.expressed.len() <= c.genome_modules),
            ),
            (
                "a 50-module body",
                of.iter().any(|c| c.genome_modules == MAX_MODULES),
            ),
        ];
        for (what, present) in checks {
            if !present {
                missing.push(format!("{kind}: {what}"));
            }
        }
        for preset in EvalPreset::ALL {
            if !of.iter().any(|c| c.settings == preset.name()) {
                missing.push(format!("{kind}: the {} preset", preset.name()));
            }
        }
    }
    missing
}

#[cfg(test)]
mod tests {
    /// The physics crates that can move a result are pinned to exact versions in the
    /// workspace's `Cargo.toml` (a caret range would let `cargo update` move results under an
    /// unchanged model version).
    #[test]
    fn the_physics_dependencies_are_pinned_exactly() {
        let manifest: toml::Table = include_str!("../../Cargo.toml").parse().unwrap();
        let deps = manifest["workspace"]["dependencies"].as_table().unwrap();
        for name in [
            "rapier3d", "parry3d", "nalgebra", "glamx", "glam", "simba", "wide", "libm",
        ] {
            let version = match &deps[name] {
                toml::Value::String(v) => v.as_str(),
                v => v["version"].as_str().unwrap(),
            };
            assert!(
                version.starts_with('='),
                "{name} is {version:?} in the workspace's Cargo.toml; pin it exactly (=x.y.z)"
            );
        }
        let lock = include_str!("../../Cargo.lock");
        assert!(
            lock.contains("name = \"rapier3d\"\nversion = \"0.36.1\""),
            "Cargo.lock's rapier3d is not 0.36.1"
        );
    }
}
