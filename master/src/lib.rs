//! The modbots master: today the genome tools of the command line; the GA, the scheduler, the
//! store and the experiments service grow here.

pub mod cli;
