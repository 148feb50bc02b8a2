//! The four controller types and the paper's mutation presets (`docs/reference.md` §5; the paper's Table 1).

use serde::{Deserialize, Serialize};

/// The controller type of a genome.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// Open-loop sine per module.
    Sine,
    /// One 45-45-15 CTRNN bound to DFS indices 0–14.
    Centralized,
    /// One 3-3-1 CTRNN per module.
    Decentralized,
    /// Two shared 3-3-1 CTRNNs, each module using one by its clone index.
    Copy,
}

impl ControllerKind {
    /// All four, in the paper's order.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Sine,
        ControllerKind::Centralized,
        ControllerKind::Decentralized,
        ControllerKind::Copy,
    ];

    /// The lowercase name used in JSON, TOML and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Sine => "sine",
            ControllerKind::Centralized => "centralized",
            ControllerKind::Decentralized => "decentralized",
            ControllerKind::Copy => "copy",
        }
    }

    /// Whether the control rate is divided by the genotype module count n (sine and
    /// decentralized); centralized and copy use it undivided.
    pub fn divides_control_by_n(self) -> bool {
        matches!(self, ControllerKind::Sine | ControllerKind::Decentralized)
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        ControllerKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown controller {s:?}: expected sine, centralized, decentralized or copy"
                )
            })
    }
}

/// Mutation rates and perturbation σ of one experiment.
///
/// `body` is always divided by n per node; `control` is divided by n only for the controllers
/// whose [`ControllerKind::divides_control_by_n`] is true.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MutationRates {
    /// The morphology rate ("Morph. rate").
    pub body: f64,
    /// The controller rate.
    pub control: f64,
    /// σ of every Gaussian perturbation: 0.5 for sine, 0.2 (neat's `mutate_power`) for CTRNNs.
    pub sigma: f64,
}

impl MutationRates {
    /// The paper's tuned pair for `kind`: (body, control) = sine 0.32/0.64, centralized
    /// 0.24/0.16, decentralized 0.24/0.48, copy 0.32/0.08.
    pub fn paper(kind: ControllerKind) -> Self {
        let (body, control) = match kind {
            ControllerKind::Sine => (0.32, 0.64),
            ControllerKind::Centralized => (0.24, 0.16),
            ControllerKind::Decentralized => (0.24, 0.48),
            ControllerKind::Copy => (0.32, 0.08),
        };
        let sigma = match kind {
            ControllerKind::Sine => 0.5,
            _ => 0.2,
        };
        MutationRates {
            body,
            control,
            sigma,
        }
    }

    /// Checks that the rates are usable probabilities' bases, naming the bad field.
    pub fn check(&self) -> Result<(), String> {
        for (name, v) in [
            ("body", self.body),
            ("control", self.control),
            ("sigma", self.sigma),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(format!("{name} rate must be a finite number >= 0, got {v}"));
            }
        }
        Ok(())
    }
}
