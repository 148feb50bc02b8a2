//! Pictures of robots: a body tree as an SVG diagram ([`body_diagram`]), and an episode's motion
//! as an animated glTF 2.0 binary ([`glb`], which needs the simulator's motion record).

#[cfg(feature = "simulator")]
mod gltf;
mod svg;

#[cfg(feature = "simulator")]
pub use gltf::glb;
pub use svg::body_diagram;
