//! `modbots genome …`: random genomes, validation, mutation and controller activation.

use super::EXIT_INVALID;
use super::input::read_text;
use anyhow::Context;
use clap::Subcommand;
use modbots_common::body::InitialBody;
use modbots_common::format::decode_documents;
use modbots_common::mutation::mutate;
use modbots_common::rng::{Rng, Stream};
use modbots_common::sensor_csv::{SensorTable, activate};
use modbots_common::settings::EvalSettingsArgs;
use modbots_common::{ControllerKind, Genome, MutationRates};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub(crate) enum GenomeCommand {
    /// Print random initial genomes as JSON lines (genome k from stream (seed, initial, k)).
    Random {
        /// Controller type: sine, centralized, decentralized or copy.
        #[arg(long)]
        controller: ControllerKind,
        /// Experiment seed.
        #[arg(long)]
        seed: u64,
        /// Number of genomes.
        #[arg(long, default_value_t = 1)]
        count: u64,
    },
    /// Check genomes (one JSON document, several, or JSON lines): a summary line each, or the
    /// errors and exit status 2.
    Validate {
        /// Genome file, or - for standard input.
        file: PathBuf,
    },
    /// Print mutated copies of genomes (control mutation, then body mutation), as JSON lines.
    /// Genome k of the file uses stream (seed, mutation, generation 0, individual k).
    Mutate {
        /// Genome file, or - for standard input.
        file: PathBuf,
        /// Seed of the mutation streams.
        #[arg(long)]
        seed: u64,
        /// Body rate (default: the paper's preset for the genome's controller).
        #[arg(long, allow_hyphen_values = true)]
        body_rate: Option<f64>,
        /// Control rate (default: the preset's).
        #[arg(long, allow_hyphen_values = true)]
        control_rate: Option<f64>,
        /// σ of the Gaussian perturbations (default: 0.5 for sine, 0.2 for CTRNNs).
        #[arg(long, allow_hyphen_values = true)]
        sigma: Option<f64>,
        /// Also print what each mutation did, as JSON on standard error.
        #[arg(long)]
        log: bool,
    },
    /// Run a genome's controller on sensor readings from CSV, without physics; prints
    /// step,module,output,action.
    Activate {
        /// Genome file (exactly one genome), or - for standard input.
        file: PathBuf,
        /// CSV with header step,module,sensor_0,sensor_1,sensor_2 (or a worker trace).
        #[arg(long, value_name = "CSV")]
        inputs: PathBuf,
        /// Controller calls to run (default: the last step in the CSV).
        #[arg(long)]
        steps: Option<u32>,
        #[command(flatten)]
        settings: EvalSettingsArgs,
    },
    /// Write a genome's expressed body (pruned as an evaluation prunes it, at neutral pose) for
    /// other simulators: MJCF for MuJoCo, URDF for ROS and Isaac (docs/export.md).
    #[command(group(clap::ArgGroup::new("format").required(true).multiple(true).args(["mjcf", "urdf"])))]
    Export {
        /// Genome file (exactly one genome), or - for standard input.
        file: PathBuf,
        /// Write the MJCF here.
        #[arg(long, value_name = "OUT.xml")]
        mjcf: Option<PathBuf>,
        /// Write the URDF here.
        #[arg(long, value_name = "OUT.urdf")]
        urdf: Option<PathBuf>,
        /// The time step and speed cap written into the files come from these settings.
        #[command(flatten)]
        settings: EvalSettingsArgs,
    },
}

pub(crate) fn run(cmd: GenomeCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        GenomeCommand::Random {
            controller,
            seed,
            count,
        } => {
            let shape = InitialBody::default();
            let mut out = std::io::stdout().lock();
            for k in 0..count {
                let mut rng = Rng::new(seed, Stream::Initial { individual: k });
                writeln!(
                    out,
                    "{}",
                    Genome::random(controller, &shape, &mut rng).to_json()
                )?;
            }
            Ok(ExitCode::SUCCESS)
        }
        GenomeCommand::Validate { file } => validate(read_text(&file)?),
        GenomeCommand::Mutate {
            file,
            seed,
            body_rate,
            control_rate,
            sigma,
            log,
        } => {
            let rates_for = |kind| {
                let preset = MutationRates::paper(kind);
                MutationRates {
                    body: body_rate.unwrap_or(preset.body),
                    control: control_rate.unwrap_or(preset.control),
                    sigma: sigma.unwrap_or(preset.sigma),
                }
            };
            // Checked before anything is printed (the presets themselves are valid).
            if let Some(e) = ControllerKind::ALL
                .into_iter()
                .find_map(|k| rates_for(k).check().err())
            {
                eprintln!("modbots: {e}");
                return Ok(ExitCode::from(EXIT_INVALID));
            }
            let genomes = match decode_all(&read_text(&file)?) {
                Ok(g) => g,
                Err(code) => return Ok(code),
            };
            let mut out = std::io::stdout().lock();
            for (k, mut genome) in genomes.into_iter().enumerate() {
                let rates = rates_for(genome.kind());
                let stream = Stream::Mutation {
                    generation: 0,
                    individual: k as u64,
                };
                let record = mutate(&mut genome, &rates, &mut Rng::new(seed, stream));
                writeln!(out, "{}", genome.to_json())?;
                if log {
                    eprintln!("{}", serde_json::to_string(&record)?);
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        GenomeCommand::Export {
            file,
            mjcf,
            urdf,
            settings,
        } => export(&file, mjcf.as_deref(), urdf.as_deref(), settings),
        GenomeCommand::Activate {
            file,
            inputs,
            steps,
            settings,
        } => {
            let settings = match settings.resolve() {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("modbots: {e}");
                    return Ok(ExitCode::from(EXIT_INVALID));
                }
            };
            if file.as_os_str() == "-" && inputs.as_os_str() == "-" {
                eprintln!("modbots: the genome and --inputs cannot both be standard input");
                return Ok(ExitCode::from(EXIT_INVALID));
            }
            let genome = match one_genome(&file, "activate")? {
                Ok(g) => g,
                Err(code) => return Ok(code),
            };
            let csv = read_text(&inputs)?;
            let table = match SensorTable::parse(&csv) {
                Ok(t) => t,
                Err(e) => {
                    eprintln!("modbots: {}: {e}", inputs.display());
                    return Ok(ExitCode::from(EXIT_INVALID));
                }
            };
            let steps = steps.unwrap_or_else(|| table.last_step());
            match activate(&genome, &settings, &table, steps) {
                Ok(text) => {
                    std::io::stdout()
                        .lock()
                        .write_all(text.as_bytes())
                        .context("write output")?;
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    eprintln!("modbots: {}: {e}", inputs.display());
                    Ok(ExitCode::from(EXIT_INVALID))
                }
            }
        }
    }
}

/// `genome export`: in a build with the simulator, which prunes and lays out the body.
#[cfg(feature = "simulator")]
fn export(
    file: &std::path::Path,
    mjcf: Option<&std::path::Path>,
    urdf: Option<&std::path::Path>,
    settings: EvalSettingsArgs,
) -> anyhow::Result<ExitCode> {
    let settings = match settings.resolve() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("modbots: {e}");
            return Ok(ExitCode::from(EXIT_INVALID));
        }
    };
    let genome = match one_genome(file, "export")? {
        Ok(g) => g,
        Err(code) => return Ok(code),
    };
    write_body_files(&genome, &settings, mjcf, urdf)?;
    Ok(ExitCode::SUCCESS)
}

/// Without the simulator there is no body to export; `genome export` says so.
#[cfg(not(feature = "simulator"))]
fn export(
    _: &std::path::Path,
    _: Option<&std::path::Path>,
    _: Option<&std::path::Path>,
    _: EvalSettingsArgs,
) -> anyhow::Result<ExitCode> {
    super::run::invalid(super::needs_simulator("genome export"))
}

/// Writes `genome`'s expressed body as MJCF and URDF where asked (`genome export`, `replay`).
#[cfg(feature = "simulator")]
pub(crate) fn write_body_files(
    genome: &Genome,
    settings: &modbots_common::EvalSettings,
    mjcf: Option<&std::path::Path>,
    urdf: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use modbots_worker::export;
    if let Some(path) = mjcf {
        std::fs::write(path, export::mjcf(genome, settings))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = urdf {
        std::fs::write(path, export::urdf(genome, settings))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// The one genome of a file, or the exit status after saying what is wrong (`what` names the
/// command).
fn one_genome(file: &std::path::Path, what: &str) -> anyhow::Result<Result<Genome, ExitCode>> {
    let mut genomes = match decode_all(&read_text(file)?) {
        Ok(g) => g,
        Err(code) => return Ok(Err(code)),
    };
    if genomes.len() != 1 {
        eprintln!(
            "modbots: {what} takes exactly one genome, the file has {}",
            genomes.len()
        );
        return Ok(Err(ExitCode::from(EXIT_INVALID)));
    }
    Ok(Ok(genomes.remove(0)))
}

/// Decodes every genome of a text, or prints all errors and returns the exit status.
fn decode_all(text: &str) -> Result<Vec<Genome>, ExitCode> {
    let docs = decode_documents(text);
    if docs.is_empty() {
        eprintln!("modbots: no genome in the input");
        return Err(ExitCode::from(EXIT_INVALID));
    }
    let mut genomes = Vec::new();
    let mut bad = false;
    let many = docs.len() > 1;
    for (k, doc) in docs.into_iter().enumerate() {
        match doc {
            Ok(g) => genomes.push(g),
            Err(e) => {
                bad = true;
                for err in e.errors {
                    if many {
                        eprintln!("genome {}: {err}", k + 1);
                    } else {
                        eprintln!("{err}");
                    }
                }
            }
        }
    }
    if bad {
        Err(ExitCode::from(EXIT_INVALID))
    } else {
        Ok(genomes)
    }
}

fn validate(text: String) -> anyhow::Result<ExitCode> {
    let docs = decode_documents(&text);
    if docs.is_empty() {
        eprintln!("modbots: no genome in the input");
        return Ok(ExitCode::from(EXIT_INVALID));
    }
    let many = docs.len() > 1;
    let mut bad = false;
    for (k, doc) in docs.into_iter().enumerate() {
        let prefix = if many {
            format!("genome {}: ", k + 1)
        } else {
            String::new()
        };
        match doc {
            Ok(g) => {
                let shape = g.shape();
                println!(
                    "{prefix}ok: {} modules, depth {}, controller {}, {} parameters",
                    shape.len(),
                    shape.depth(),
                    g.kind(),
                    g.parameter_count()
                );
            }
            Err(e) => {
                bad = true;
                for err in e.errors {
                    eprintln!("{prefix}{err}");
                }
            }
        }
    }
    Ok(if bad {
        ExitCode::from(EXIT_INVALID)
    } else {
        ExitCode::SUCCESS
    })
}
