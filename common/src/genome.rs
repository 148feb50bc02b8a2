//! The genome: a body tree plus the controller it carries.
//!
//! The controller type decides what each module gene carries ([`crate::body::Module::local`]):
//! sine parameters, a whole 3-3-1 network, a copy clone index, or nothing (centralized, whose one
//! network lives beside the body).

use crate::body::{Body, InitialBody};
use crate::controller::neat_genome::{NeatConfig, Network};
use crate::controller::sine::SineParams;
use crate::presets::ControllerKind;
use crate::rng::Rng;

/// Which of the two shared networks a module of a copy genome uses.
pub type CloneIndex = u8;

/// A complete genome of one of the four controller types.
#[derive(Debug, Clone, PartialEq)]
pub enum Genome {
    /// Open-loop sine: each module carries (A, φ, O).
    Sine {
        /// The body, each module with its sine parameters.
        body: Body<SineParams>,
    },
    /// One 3-3-1 network per module.
    Decentralized {
        /// The body, each module with its own network.
        body: Body<Network>,
    },
    /// Two shared 3-3-1 networks; each module names the one it runs.
    Copy {
        /// The body, each module with its clone index (0 or 1).
        body: Body<CloneIndex>,
        /// Clone 0 and clone 1.
        clones: [Network; 2],
    },
    /// One 45-45-15 network over DFS indices 0–14.
    Centralized {
        /// The body (modules carry no controller).
        body: Body<()>,
        /// The central network.
        network: Network,
    },
}

impl Genome {
    /// A random initial genome (`docs/reference.md` §2): a random body shape, then its
    /// controllers (see [`Genome::with_random_controllers`]).
    pub fn random(kind: ControllerKind, shape: &InitialBody, rng: &mut Rng) -> Genome {
        let body = Body::from_tree(shape.sample_shape(rng));
        Genome::with_random_controllers(kind, body, rng)
    }

    /// A given body with random initial controllers, drawn as for an initial genome: sine and
    /// decentralized draw one independent controller per module in DFS order; copy draws one
    /// network and clones it; centralized draws one 45-45-15 network.
    pub fn with_random_controllers(kind: ControllerKind, body: Body<()>, rng: &mut Rng) -> Genome {
        match kind {
            ControllerKind::Sine => Genome::Sine {
                body: body.map_locals(|_, ()| SineParams::random(rng)),
            },
            ControllerKind::Decentralized => Genome::Decentralized {
                body: body.map_locals(|_, ()| NeatConfig::THREE_TO_ONE.random_network(rng)),
            },
            ControllerKind::Copy => {
                let net = NeatConfig::THREE_TO_ONE.random_network(rng);
                Genome::Copy {
                    body: body.map_locals(|_, ()| 0),
                    clones: [net.clone(), net],
                }
            }
            ControllerKind::Centralized => Genome::Centralized {
                body,
                network: NeatConfig::FORTY_FIVE_TO_FIFTEEN.random_network(rng),
            },
        }
    }

    /// The controller type.
    pub fn kind(&self) -> ControllerKind {
        match self {
            Genome::Sine { .. } => ControllerKind::Sine,
            Genome::Decentralized { .. } => ControllerKind::Decentralized,
            Genome::Copy { .. } => ControllerKind::Copy,
            Genome::Centralized { .. } => ControllerKind::Centralized,
        }
    }

    /// Genotype module count n (the root and unexpressed modules included).
    pub fn module_count(&self) -> usize {
        match self {
            Genome::Sine { body } => body.len(),
            Genome::Decentralized { body } => body.len(),
            Genome::Copy { body, .. } => body.len(),
            Genome::Centralized { body, .. } => body.len(),
        }
    }

    /// The body's shape without controllers (angles and children only).
    pub fn shape(&self) -> Body<()> {
        fn strip<L>(b: &Body<L>) -> Body<()> {
            Body::from_modules_unchecked(
                b.modules()
                    .iter()
                    .map(|m| crate::body::Module {
                        angle: m.angle,
                        children: m.children,
                        local: (),
                    })
                    .collect(),
            )
        }
        match self {
            Genome::Sine { body } => strip(body),
            Genome::Decentralized { body } => strip(body),
            Genome::Copy { body, .. } => strip(body),
            Genome::Centralized { body, .. } => body.clone(),
        }
    }

    /// Number of real-valued controller parameters: 3 per sine module; a bias and a response per
    /// node and a weight per connection of every network the genome holds.
    pub fn parameter_count(&self) -> usize {
        match self {
            Genome::Sine { body } => 3 * body.len(),
            Genome::Decentralized { body } => body
                .modules()
                .iter()
                .map(|m| m.local.parameter_count())
                .sum(),
            Genome::Copy { clones, .. } => clones.iter().map(Network::parameter_count).sum(),
            Genome::Centralized { network, .. } => network.parameter_count(),
        }
    }
}
