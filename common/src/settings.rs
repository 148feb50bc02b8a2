//! `EvalSettings`: everything that changes an evaluation but is not in the genome.
//!
//! One type, one TOML section (`[eval]`), sent with every job, stored with every run and part of
//! the fitness-cache key. The field names are the TOML keys; the same names in kebab case are the
//! command-line flags of `modbots genome activate` and `modbots-worker eval`.
//!
//! Durations are integer step counts so that an episode's length never depends on floating-point
//! accumulation or on the machine's speed.

use crate::controller::ctrnn::CtrnnUpdate;
use serde::{Deserialize, Serialize};

/// Evaluation settings. The defaults are the new system's episode (`docs/reference.md` §6.7): 0.02 s physics steps,
/// 10 per 0.2 s control step, a 2 s settle (10 control steps) and 100 controller calls (20 s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalSettings {
    /// Physics time step in seconds.
    pub physics_step: f64,
    /// Physics steps per control step (the control step is their product, 0.2 s).
    pub physics_steps_per_control: u32,
    /// Control steps of settling before the first controller call (targets 0, controllers not
    /// called).
    pub settle_steps: u32,
    /// Controller calls after the settle.
    pub controller_steps: u32,
    /// Where the end point is observed: `false` (default) after the last controller call's
    /// physics; `true` at the last call itself, before its physics, as the original did (its
    /// last action was never measured).
    pub end_at_last_call: bool,
    /// Stop an episode early when the robot has not moved (`docs/reference.md` §6.9).
    pub early_stop: bool,
    /// Control steps after the settle until the first early-stop check (20: t = 6 s, a 4 s
    /// window against the end of the settle).
    pub early_stop_first: u32,
    /// Control steps between later checks, each against the previous check (10: 2 s).
    pub early_stop_every: u32,
    /// "Not moved": every coordinate of the tracked point within this distance.
    pub early_stop_tolerance: f64,
    /// World angular speed cap in rad/s applied to every body after each physics step (the
    /// original engine's 7 rad/s; 0 turns it off).
    pub angular_speed_cap: f64,
    /// Health guard: a body moving faster than this (units/s), or any non-finite state, ends the
    /// episode as `failed`. Falling from spawn reaches about 7; walking a few units/s.
    pub max_body_speed: f64,
    /// CTRNN update rule and output timing (neat-python 0.92's one-step lag by default).
    pub ctrnn_update: CtrnnUpdate,
}

impl Default for EvalSettings {
    fn default() -> Self {
        EvalSettings {
            physics_step: 0.02,
            physics_steps_per_control: 10,
            settle_steps: 10,
            controller_steps: 100,
            end_at_last_call: false,
            early_stop: true,
            early_stop_first: 20,
            early_stop_every: 10,
            early_stop_tolerance: 0.1,
            angular_speed_cap: 7.0,
            max_body_speed: 100.0,
            ctrnn_update: CtrnnUpdate::Neat092,
        }
    }
}

/// Named starting points for [`EvalSettings`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalPreset {
    /// The new system's 2 s settle + 20 s controller episode (the defaults).
    Paper,
    /// The original's 100 control steps with the settle included: 10 settle steps, 90
    /// controller calls, end observed at the last call (t = 19.8 s).
    OriginalTiming,
}

impl EvalPreset {
    /// Every preset.
    pub const ALL: [EvalPreset; 2] = [EvalPreset::Paper, EvalPreset::OriginalTiming];

    /// The preset's name, as `--eval-preset` takes it.
    pub fn name(self) -> &'static str {
        match self {
            EvalPreset::Paper => "paper",
            EvalPreset::OriginalTiming => "original-timing",
        }
    }
}

impl std::str::FromStr for EvalPreset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        EvalPreset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown evaluation preset {s:?}: expected \"paper\" or \"original-timing\""
                )
            })
    }
}

impl EvalSettings {
    /// The settings of a preset.
    pub fn preset(preset: EvalPreset) -> Self {
        match preset {
            EvalPreset::Paper => EvalSettings::default(),
            EvalPreset::OriginalTiming => EvalSettings {
                controller_steps: 90,
                end_at_last_call: true,
                ..EvalSettings::default()
            },
        }
    }

    /// The control step in seconds: `physics_step × physics_steps_per_control`.
    pub fn control_step(&self) -> f64 {
        self.physics_step * f64::from(self.physics_steps_per_control)
    }

    /// Reads the `[eval]` table of a TOML document (other tables, such as an experiment
    /// config's, are left to their owners). Unknown keys inside `[eval]` are errors.
    pub fn from_toml_document(text: &str) -> Result<Self, String> {
        let doc: toml::Table = text.parse().map_err(|e| format!("invalid TOML: {e}"))?;
        let Some(eval) = doc.get("eval") else {
            return Err("no [eval] table in the settings file".into());
        };
        let settings: EvalSettings = eval
            .clone()
            .try_into()
            .map_err(|e| format!("[eval]: {e}"))?;
        settings.check()?;
        Ok(settings)
    }

    /// The settings as a TOML document with an `[eval]` table.
    pub fn to_toml_document(&self) -> String {
        #[derive(Serialize)]
        struct Doc<'a> {
            eval: &'a EvalSettings,
        }
        toml::to_string(&Doc { eval: self }).expect("settings serialize")
    }

    /// Rejects settings no episode can run with, naming the field.
    pub fn check(&self) -> Result<(), String> {
        let positive = [
            ("physics_step", self.physics_step),
            ("early_stop_tolerance", self.early_stop_tolerance),
            ("max_body_speed", self.max_body_speed),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("eval.{name} must be a finite number > 0, got {v}"));
            }
        }
        if !(self.angular_speed_cap.is_finite() && self.angular_speed_cap >= 0.0) {
            return Err(format!(
                "eval.angular_speed_cap must be a finite number >= 0 (0 = off), got {}",
                self.angular_speed_cap
            ));
        }
        let counts = [
            ("physics_steps_per_control", self.physics_steps_per_control),
            ("controller_steps", self.controller_steps),
            ("early_stop_first", self.early_stop_first),
            ("early_stop_every", self.early_stop_every),
        ];
        for (name, v) in counts {
            if v == 0 {
                return Err(format!("eval.{name} must be at least 1"));
            }
        }
        let total = u64::from(self.settle_steps) + u64::from(self.controller_steps);
        if total * u64::from(self.physics_steps_per_control) > 10_000_000 {
            return Err(format!(
                "eval: an episode of {total} control steps × {} physics steps is too long",
                self.physics_steps_per_control
            ));
        }
        Ok(())
    }
}

/// Command-line flags for every [`EvalSettings`] field, shared by `modbots genome activate` and
/// `modbots-worker eval` so the two always speak the same names.
#[cfg(feature = "cli")]
#[derive(Debug, Clone, Default, clap::Args)]
pub struct EvalSettingsArgs {
    /// TOML file with an [eval] table (flags override it).
    #[arg(long, value_name = "FILE.toml")]
    pub settings: Option<std::path::PathBuf>,
    /// Start from a preset: paper (default) or original-timing.
    #[arg(long, value_name = "NAME")]
    pub eval_preset: Option<EvalPreset>,
    /// Physics time step in seconds.
    #[arg(long, allow_hyphen_values = true)]
    pub physics_step: Option<f64>,
    /// Physics steps per control step.
    #[arg(long)]
    pub physics_steps_per_control: Option<u32>,
    /// Settle control steps before the first controller call.
    #[arg(long)]
    pub settle_steps: Option<u32>,
    /// Controller calls after the settle.
    #[arg(long)]
    pub controller_steps: Option<u32>,
    /// Observe the end point at the last controller call (the original's timing).
    #[arg(long)]
    pub end_at_last_call: Option<bool>,
    /// Early stop when the robot has not moved.
    #[arg(long)]
    pub early_stop: Option<bool>,
    /// Control steps after the settle until the first early-stop check.
    #[arg(long)]
    pub early_stop_first: Option<u32>,
    /// Control steps between later early-stop checks.
    #[arg(long)]
    pub early_stop_every: Option<u32>,
    /// Early-stop distance per coordinate.
    #[arg(long, allow_hyphen_values = true)]
    pub early_stop_tolerance: Option<f64>,
    /// Angular speed cap in rad/s (0 = off).
    #[arg(long, allow_hyphen_values = true)]
    pub angular_speed_cap: Option<f64>,
    /// Health guard: largest body speed in units/s before the episode fails.
    #[arg(long, allow_hyphen_values = true)]
    pub max_body_speed: Option<f64>,
    /// CTRNN update rule: neat-0.92 (default, one-step output lag) or corrected.
    #[arg(long, value_name = "RULE")]
    pub ctrnn_update: Option<CtrnnUpdate>,
}

#[cfg(feature = "cli")]
impl EvalSettingsArgs {
    /// Resolves the settings: the file (or the preset, or the defaults), then each flag given.
    pub fn resolve(&self) -> Result<EvalSettings, String> {
        let mut s = match (&self.settings, self.eval_preset) {
            (Some(_), Some(_)) => {
                return Err("give either --settings or --eval-preset, not both".into());
            }
            (Some(path), None) => {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
                EvalSettings::from_toml_document(&text)
                    .map_err(|e| format!("{}: {e}", path.display()))?
            }
            (None, preset) => EvalSettings::preset(preset.unwrap_or(EvalPreset::Paper)),
        };
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f { s.$f = v; } )* };
        }
        set!(
            physics_step,
            physics_steps_per_control,
            settle_steps,
            controller_steps,
            end_at_last_call,
            early_stop,
            early_stop_first,
            early_stop_every,
            early_stop_tolerance,
            angular_speed_cap,
            max_body_speed,
            ctrnn_update
        );
        s.check()?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_unknown_keys() {
        let s = EvalSettings::preset(EvalPreset::OriginalTiming);
        let text = s.to_toml_document();
        assert_eq!(EvalSettings::from_toml_document(&text).unwrap(), s);
        let partial = "[eval]\ncontroller_steps = 5\nctrnn_update = \"corrected\"\n";
        let p = EvalSettings::from_toml_document(partial).unwrap();
        assert_eq!(p.controller_steps, 5);
        assert_eq!(p.ctrnn_update, CtrnnUpdate::Corrected);
        assert_eq!(p.physics_step, 0.02);
        let err = EvalSettings::from_toml_document("[eval]\ncontroler_steps = 5\n").unwrap_err();
        assert!(err.contains("controler_steps"), "{err}");
        let err = EvalSettings::from_toml_document("[eval]\nphysics_step = 0.0\n").unwrap_err();
        assert!(err.contains("eval.physics_step"), "{err}");
        assert!(EvalSettings::from_toml_document("[other]\n").is_err());
    }

    #[test]
    fn default_control_step_is_a_fifth_of_a_second() {
        assert!((EvalSettings::default().control_step() - 0.2).abs() < 1e-15);
    }
}
