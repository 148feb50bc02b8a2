//! The controller of a whole robot during one evaluation: genome in, per-module actions out.
//!
//! This is what the simulator calls once per control step after the settle, and what
//! `modbots genome activate` runs without physics, so both produce the same numbers.

use super::ctrnn::{Ctrnn, CtrnnUpdate};
use super::sine::SineParams;
use crate::genome::Genome;
use crate::settings::EvalSettings;

/// Number of modules the centralized network sees and drives (DFS indices 0–14).
pub const CENTRAL_MODULES: usize = 15;

/// Sensor readings of one module: its top, +x and −x faces.
pub type Sensors = [f64; 3];

/// A robot controller with its per-evaluation state (reset at creation).
#[derive(Debug, Clone)]
pub struct RobotController {
    kind: Kind,
    control_step: f64,
    calls: u32,
    inputs: Vec<f64>,
}

#[derive(Debug, Clone)]
enum Kind {
    Sine(Vec<SineParams>),
    /// One network instance per module (decentralized: its own; copy: a private instance of its
    /// clone, so parameters are shared while state is per module).
    PerModule(Vec<Ctrnn>),
    Central {
        net: Ctrnn,
        modules: usize,
    },
}

/// The values of one control step for one module.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModuleAction {
    /// The raw controller value (network output or sine value); 0 for a centralized module
    /// beyond the network's outputs.
    pub output: f64,
    /// The value after the forcing rules (root, centralized index ≥ 15 → 0): the value the hinge
    /// target is computed from, by 2·atan(action).
    pub action: f64,
}

impl RobotController {
    /// Builds the controller of `genome` with fresh state.
    pub fn new(genome: &Genome, settings: &EvalSettings) -> Self {
        let update: CtrnnUpdate = settings.ctrnn_update;
        let kind = match genome {
            Genome::Sine { body } => Kind::Sine(body.modules().iter().map(|m| m.local).collect()),
            Genome::Decentralized { body } => Kind::PerModule(
                body.modules()
                    .iter()
                    .map(|m| Ctrnn::new(&m.local, 3, 1, update))
                    .collect(),
            ),
            Genome::Copy { body, clones } => {
                let compiled = clones.each_ref().map(|c| Ctrnn::new(c, 3, 1, update));
                Kind::PerModule(
                    body.modules()
                        .iter()
                        .map(|m| compiled[usize::from(m.local)].clone())
                        .collect(),
                )
            }
            Genome::Centralized { body, network } => Kind::Central {
                net: Ctrnn::new(network, 3 * CENTRAL_MODULES, CENTRAL_MODULES, update),
                modules: body.len(),
            },
        };
        RobotController {
            kind,
            control_step: settings.control_step(),
            calls: 0,
            inputs: vec![0.0; 3 * CENTRAL_MODULES],
        }
    }

    /// Number of modules this controller drives (the genome's n).
    pub fn modules(&self) -> usize {
        match &self.kind {
            Kind::Sine(p) => p.len(),
            Kind::PerModule(n) => n.len(),
            Kind::Central { modules, .. } => *modules,
        }
    }

    /// One controller call. `sensors[i]` are module i's readings (0 for absent or unexpressed
    /// modules); `out[i]` receives module i's output and action. Calls are numbered from 1: the
    /// sine law uses t = call × control step.
    pub fn step(&mut self, sensors: &[Sensors], out: &mut [ModuleAction]) {
        assert_eq!(
            sensors.len(),
            self.modules(),
            "one sensor triple per module"
        );
        assert_eq!(out.len(), self.modules(), "one action per module");
        self.calls += 1;
        let dt = self.control_step;
        match &mut self.kind {
            Kind::Sine(params) => {
                let t = f64::from(self.calls) * dt;
                for (o, p) in out.iter_mut().zip(params.iter()) {
                    let y = p.output(t);
                    *o = ModuleAction {
                        output: y,
                        action: y,
                    };
                }
            }
            Kind::PerModule(nets) => {
                for ((o, net), s) in out.iter_mut().zip(nets.iter_mut()).zip(sensors) {
                    let y = net.advance(s, dt, dt)[0];
                    *o = ModuleAction {
                        output: y,
                        action: y,
                    };
                }
            }
            Kind::Central { net, .. } => {
                self.inputs.fill(0.0);
                for (chunk, s) in self.inputs.chunks_exact_mut(3).zip(sensors) {
                    chunk.copy_from_slice(s);
                }
                let y = net.advance(&self.inputs, dt, dt);
                for (i, o) in out.iter_mut().enumerate() {
                    let v = y.get(i).copied().unwrap_or(0.0);
                    let action = if i < CENTRAL_MODULES { v } else { 0.0 };
                    *o = ModuleAction { output: v, action };
                }
            }
        }
        // The root is un-actuated for every controller.
        if let Some(root) = out.first_mut() {
            root.action = 0.0;
        }
    }
}
