//! The modbots worker. It will own the simulation (layout, rapier world, pruning, sensors,
//! episode, fitness) and the `Evaluator` service; today it resolves and reports the evaluation
//! settings every episode will run with, through the same flags `eval` will take.

pub mod cli;
