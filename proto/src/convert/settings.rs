//! Evaluation settings on the wire, checked as a settings file is.

use super::{WireError, err};
use crate::pb;
use modbots_common::EvalSettings;
use modbots_common::controller::ctrnn::CtrnnUpdate;

/// Settings as their wire message.
pub fn settings_to_proto(s: &EvalSettings) -> pb::EvalSettings {
    let EvalSettings {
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
        ctrnn_update,
    } = *s;
    pb::EvalSettings {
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
        ctrnn_update: ctrnn_update.name().into(),
    }
}

/// Settings from their wire message, checked as a settings file is.
pub fn settings_from_proto(s: &pb::EvalSettings) -> Result<EvalSettings, WireError> {
    let pb::EvalSettings {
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
        ref ctrnn_update,
    } = *s;
    let ctrnn_update: CtrnnUpdate = ctrnn_update
        .parse()
        .map_err(|e: String| err("settings.ctrnn_update", e))?;
    let settings = EvalSettings {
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
        ctrnn_update,
    };
    settings.check().map_err(|e| err("settings", e))?;
    Ok(settings)
}
