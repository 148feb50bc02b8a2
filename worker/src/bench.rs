//! `modbots-worker bench`: episode cost and joint accuracy on the paper's body distribution,
//! defined so that a MuJoCo benchmark of the same bodies, drive, limits and timing can be
//! compared with it as a ratio measured in one run (`docs/simulation.md` describes the
//! measurement).
//!
//! Each body is timed in a full 22 s episode with early stop off, on one thread, in CPU time of
//! that thread; world building (layout, pruning, the rapier world) is timed separately. The
//! joint accuracy comes from a second, untimed run of the same episode with the accuracy probe,
//! so measuring it does not slow the timed run. Episodes are bit-identical, so both runs see the
//! same motion.

use crate::episode::{Accuracy, Probes, prepare_variant, run_prepared};
use crate::model::{Solver, Variant};
use modbots_common::body::InitialBody;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{ControllerKind, EvalSettings, Genome, Status};
use serde::Serialize;

/// What to benchmark.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// Number of bodies.
    pub count: u64,
    /// Seed of the bodies (body i is initial genome i of this seed).
    pub seed: u64,
    /// Controller of the bodies.
    pub controller: ControllerKind,
    /// Exactly this many modules per body (drawn from the initial distribution by rejection),
    /// or the distribution itself.
    pub modules: Option<usize>,
    /// The model, or a variant of its solver for a study (`docs/simulation.md`).
    pub variant: Variant,
}

/// The benchmark's figures.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// 1000 ÷ the median CPU milliseconds of one episode (building excluded).
    pub episodes_per_core_second: f64,
    /// Median CPU ms of one episode.
    pub episode_ms_median: f64,
    /// 90th-percentile CPU ms of one episode.
    pub episode_ms_p90: f64,
    /// Median CPU ms to build a robot's world (layout, pruning, bodies, joints).
    pub build_ms_median: f64,
    /// Mean CPU ms of a whole evaluation, world building and episode: what one costs a worker
    /// (or the Python package's `evaluate`, which `python/bench/threads.py` compares with it).
    pub evaluation_ms_mean: f64,
    /// Physics steps per CPU second over all episodes.
    pub steps_per_second: f64,
    /// 90th percentile over episodes of each episode's largest joint-limit overshoot during
    /// control, degrees.
    pub limit_excess_deg_p90: f64,
    /// 90th percentile over episodes of each episode's largest hinge anchor gap during control.
    pub anchor_gap_p90: f64,
    /// Largest angular speed seen after any physics step, rad/s (the cap is 7).
    pub max_angular_speed: f64,
    /// Episodes measured.
    pub count: u64,
    /// Mean genotype and expressed module counts of the bodies.
    pub modules_mean: f64,
    /// Mean expressed modules.
    pub expressed_mean: f64,
    /// Episodes that ended `failed` (they are still timed).
    pub failed: u64,
    /// Controller of the bodies.
    pub controller: String,
    /// Seed of the bodies.
    pub seed: u64,
    /// The solver the episodes ran with.
    pub solver: Solver,
    /// Whether that is the model's (otherwise the figures are a study's, not the model
    /// version's).
    pub model_solver: bool,
}

/// CPU time of the calling thread, in milliseconds.
fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_THREAD_CPUTIME_ID is valid
    // on every Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6
}

fn percentile(values: &mut [f64], p: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    if values.is_empty() {
        return f64::NAN;
    }
    // Nearest-rank on the sorted values, linear between neighbours.
    let pos = p * (values.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    values[lo] + (values[hi] - values[lo]) * (pos - lo as f64)
}

/// Draws of the initial distribution after which a body size is given up.
const MAX_DRAWS: u64 = 10_000_000;

/// The bodies of a benchmark configuration: the first `count` initial genomes of the seed, or
/// the first of exactly `modules` modules. A size the initial distribution (almost) never
/// draws is refused after [`MAX_DRAWS`] draws, naming the largest size drawn.
pub fn bodies(config: &BenchConfig) -> Result<Vec<Genome>, String> {
    let shape = InitialBody::default();
    if let Some(k) = config.modules.filter(|&k| k < shape.min_modules) {
        return Err(format!(
            "--modules {k}: the initial distribution draws bodies of at least {} modules",
            shape.min_modules
        ));
    }
    let mut out = Vec::new();
    let mut i = 0u64;
    let mut largest = 0;
    while (out.len() as u64) < config.count {
        let g = Genome::random(
            config.controller,
            &shape,
            &mut Rng::new(config.seed, Stream::Initial { individual: i }),
        );
        i += 1;
        largest = largest.max(g.module_count());
        if config.modules.is_none_or(|k| g.module_count() == k) {
            out.push(g);
        }
        if i >= MAX_DRAWS {
            return Err(format!(
                "--modules {}: only {} of the {} bodies found in {MAX_DRAWS} draws of the initial distribution (the largest drawn had {largest} modules)",
                config.modules.unwrap_or(0),
                out.len(),
                config.count
            ));
        }
    }
    Ok(out)
}

/// Runs the benchmark; the error says why the bodies could not be drawn.
pub fn run(config: &BenchConfig) -> Result<BenchReport, String> {
    let settings = EvalSettings {
        early_stop: false,
        ..EvalSettings::default()
    };
    let genomes = bodies(config)?;
    let (mut episode_ms, mut build_ms, mut excess, mut gaps) = (vec![], vec![], vec![], vec![]);
    let (mut steps, mut failed, mut modules, mut expressed, mut max_w) =
        (0u64, 0u64, 0usize, 0usize, 0.0f64);
    for g in &genomes {
        let t0 = thread_cpu_ms();
        let prepared = prepare_variant(g, &settings, config.variant);
        let t1 = thread_cpu_ms();
        let r = run_prepared(prepared, g, &settings, Probes::default());
        let t2 = thread_cpu_ms();
        build_ms.push(t1 - t0);
        episode_ms.push(t2 - t1);
        steps += r.sim_steps.unwrap_or(0);
        failed += u64::from(matches!(r.status, Status::Failed { .. }));
        modules += g.module_count();
        expressed += r.expressed.len();

        let mut acc = Accuracy::default();
        let again = run_prepared(
            prepare_variant(g, &settings, config.variant),
            g,
            &settings,
            Probes {
                accuracy: Some(&mut acc),
                ..Probes::default()
            },
        );
        debug_assert_eq!(again, r, "episodes are deterministic");
        excess.push(acc.limit_excess_deg);
        gaps.push(acc.anchor_gap);
        max_w = max_w.max(acc.max_angular_speed);
    }
    let total_ms: f64 = episode_ms.iter().sum();
    let n = genomes.len() as f64;
    let evaluation_ms_mean = (total_ms + build_ms.iter().sum::<f64>()) / n;
    let median = percentile(&mut episode_ms.clone(), 0.5);
    Ok(BenchReport {
        episodes_per_core_second: 1000.0 / median,
        episode_ms_median: median,
        episode_ms_p90: percentile(&mut episode_ms, 0.9),
        build_ms_median: percentile(&mut build_ms, 0.5),
        evaluation_ms_mean,
        steps_per_second: steps as f64 / (total_ms / 1000.0),
        limit_excess_deg_p90: percentile(&mut excess, 0.9),
        anchor_gap_p90: percentile(&mut gaps, 0.9),
        max_angular_speed: max_w,
        count: genomes.len() as u64,
        modules_mean: modules as f64 / n,
        expressed_mean: expressed as f64 / n,
        failed,
        controller: config.controller.name().into(),
        seed: config.seed,
        solver: config.variant.solver,
        model_solver: config.variant.solver == Solver::MODEL,
    })
}
