//! The four controllers: sine, and CTRNNs in three arrangements (decentralized, copy,
//! centralized), plus the per-robot runtime that drives them.

pub mod ctrnn;
pub mod neat_genome;
pub mod robot;
pub mod sine;
