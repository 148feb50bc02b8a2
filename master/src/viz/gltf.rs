//! An episode as an animated glTF 2.0 binary (`.glb`): every collider box of the robot, the floor,
//! and one animation that moves each rigid body at every physics step (50 Hz). Opens in any
//! glTF viewer (Blender, three.js, the Khronos sample viewer). Written against the glTF 2.0
//! specification, the document as serde structs: one buffer, a unit cube mesh scaled per box,
//! LINEAR samplers.

use modbots_worker::motion::Motion;
use modbots_worker::prune::FLOOR_Y;
use serde::Serialize;

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;

/// The glTF document (the parts of the specification this writer uses).
#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Document {
    asset: Asset,
    scene: usize,
    scenes: Vec<Scene>,
    nodes: Vec<Node>,
    meshes: Vec<Mesh>,
    materials: Vec<Material>,
    animations: Vec<Animation>,
    buffers: Vec<BufferInfo>,
    buffer_views: Vec<BufferView>,
    accessors: Vec<Accessor>,
}

#[derive(Serialize)]
struct Asset {
    version: &'static str,
    generator: &'static str,
}

#[derive(Serialize)]
struct Scene {
    name: &'static str,
    nodes: Vec<usize>,
}

#[derive(Serialize, Default)]
struct Node {
    #[serde(skip_serializing_if = "Option::is_none")]
    name: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    mesh: Option<usize>,
    translation: [f32; 3],
    #[serde(skip_serializing_if = "Option::is_none")]
    rotation: Option<[f32; 4]>,
    /// f64: the floor's scale is exact decimal text; the boxes' come from f32 (widened).
    #[serde(skip_serializing_if = "Option::is_none")]
    scale: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    children: Option<Vec<usize>>,
}

#[derive(Serialize)]
struct Mesh {
    name: &'static str,
    primitives: Vec<Primitive>,
}

#[derive(Serialize)]
struct Primitive {
    attributes: Attributes,
    indices: usize,
    material: usize,
}

#[derive(Serialize)]
#[allow(non_snake_case)]
struct Attributes {
    POSITION: usize,
    NORMAL: usize,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Material {
    name: &'static str,
    pbr_metallic_roughness: Pbr,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Pbr {
    base_color_factor: [f64; 4],
    metallic_factor: f64,
    roughness_factor: f64,
}

#[derive(Serialize)]
struct Animation {
    name: &'static str,
    samplers: Vec<Sampler>,
    channels: Vec<Channel>,
}

#[derive(Serialize)]
struct Sampler {
    input: usize,
    output: usize,
    interpolation: &'static str,
}

#[derive(Serialize)]
struct Channel {
    sampler: usize,
    target: Target,
}

#[derive(Serialize)]
struct Target {
    node: usize,
    path: &'static str,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct BufferInfo {
    byte_length: usize,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct BufferView {
    buffer: usize,
    byte_offset: usize,
    byte_length: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    target: Option<u32>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Accessor {
    buffer_view: usize,
    component_type: u32,
    count: usize,
    #[serde(rename = "type")]
    kind: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    min: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    max: Option<Vec<f32>>,
}

/// The shape of an accessor's elements.
#[derive(Clone, Copy)]
enum Kind {
    Scalar,
    Vec3,
    Vec4,
}

impl Kind {
    fn width(self) -> usize {
        match self {
            Kind::Scalar => 1,
            Kind::Vec3 => 3,
            Kind::Vec4 => 4,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Kind::Scalar => "SCALAR",
            Kind::Vec3 => "VEC3",
            Kind::Vec4 => "VEC4",
        }
    }
}

/// The binary buffer and the views and accessors into it.
#[derive(Default)]
struct Buffer {
    bytes: Vec<u8>,
    views: Vec<BufferView>,
    accessors: Vec<Accessor>,
}

impl Buffer {
    /// Appends `data` as a new view and accessor; returns the accessor's index.
    fn add_f32(&mut self, data: &[f32], kind: Kind, target: Option<u32>, bounds: bool) -> usize {
        let width = kind.width();
        let offset = self.bytes.len();
        for v in data {
            self.bytes.extend_from_slice(&v.to_le_bytes());
        }
        self.views.push(BufferView {
            buffer: 0,
            byte_offset: offset,
            byte_length: data.len() * 4,
            target,
        });
        let (min, max) = if bounds {
            let (mut lo, mut hi) = (vec![f32::INFINITY; width], vec![f32::NEG_INFINITY; width]);
            for chunk in data.chunks(width) {
                for (i, &v) in chunk.iter().enumerate() {
                    lo[i] = lo[i].min(v);
                    hi[i] = hi[i].max(v);
                }
            }
            (Some(lo), Some(hi))
        } else {
            (None, None)
        };
        self.accessors.push(Accessor {
            buffer_view: self.views.len() - 1,
            component_type: FLOAT,
            count: data.len() / width,
            kind: kind.name(),
            min,
            max,
        });
        self.accessors.len() - 1
    }

    fn add_indices(&mut self, data: &[u16]) -> usize {
        let offset = self.bytes.len();
        for v in data {
            self.bytes.extend_from_slice(&v.to_le_bytes());
        }
        while !self.bytes.len().is_multiple_of(4) {
            self.bytes.push(0);
        }
        self.views.push(BufferView {
            buffer: 0,
            byte_offset: offset,
            byte_length: data.len() * 2,
            target: Some(ELEMENT_ARRAY_BUFFER),
        });
        self.accessors.push(Accessor {
            buffer_view: self.views.len() - 1,
            component_type: UNSIGNED_SHORT,
            count: data.len(),
            kind: Kind::Scalar.name(),
            min: None,
            max: None,
        });
        self.accessors.len() - 1
    }
}

/// A unit cube centred on the origin, four vertices per face (so normals are flat):
/// (positions, normals, indices).
fn unit_cube() -> (Vec<f32>, Vec<f32>, Vec<u16>) {
    let (mut pos, mut nor, mut idx) = (Vec::new(), Vec::new(), Vec::new());
    for axis in 0..3 {
        for sign in [1.0f32, -1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = (pos.len() / 3) as u16;
            for (a, b) in [(-0.5f32, -0.5f32), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)] {
                let mut p = [0.0f32; 3];
                p[axis] = 0.5 * sign;
                p[u] = a;
                p[v] = b * sign; // keeps the winding counter-clockwise seen from outside
                pos.extend_from_slice(&p);
                let mut n = [0.0f32; 3];
                n[axis] = sign;
                nor.extend_from_slice(&n);
            }
            idx.extend_from_slice(&[base, base + 1, base + 2, base, base + 2, base + 3]);
        }
    }
    (pos, nor, idx)
}

/// The episode as a `.glb` file's bytes.
pub fn glb(motion: &Motion) -> Vec<u8> {
    let mut buffer = Buffer::default();
    let (pos, nor, idx) = unit_cube();
    let positions = buffer.add_f32(&pos, Kind::Vec3, Some(ARRAY_BUFFER), true);
    let normals = buffer.add_f32(&nor, Kind::Vec3, Some(ARRAY_BUFFER), false);
    let indices = buffer.add_indices(&idx);
    let times = buffer.add_f32(&motion.times, Kind::Scalar, None, true);

    let mesh = |name, material| Mesh {
        name,
        primitives: vec![Primitive {
            attributes: Attributes {
                POSITION: positions,
                NORMAL: normals,
            },
            indices,
            material,
        }],
    };
    let meshes = vec![mesh("module box", 0), mesh("floor", 1)];

    // Node 0: the floor, a thin slab whose top is the floor plane.
    let mut nodes = vec![Node {
        name: Some("floor".into()),
        mesh: Some(1),
        translation: [0.0, FLOOR_Y as f32 - 0.05, 0.0],
        scale: Some([60.0, 0.1, 60.0]),
        ..Node::default()
    }];
    let mut roots = vec![0];
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    for (b, boxes) in motion.bodies.iter().enumerate() {
        let first_box = nodes.len() + 1;
        let body_node = nodes.len();
        let (t0, r0) = motion
            .frames
            .first()
            .map_or(([0.0; 3], [0.0, 0.0, 0.0, 1.0]), |f| f[b]);
        nodes.push(Node {
            name: Some(if b == 0 {
                "root proximal".to_string()
            } else {
                format!("body {b}")
            }),
            translation: t0,
            rotation: Some(r0),
            children: Some((first_box..first_box + boxes.len()).collect()),
            ..Node::default()
        });
        for bx in boxes {
            nodes.push(Node {
                mesh: Some(0),
                translation: bx.translation,
                rotation: Some(bx.rotation),
                scale: Some(bx.half.map(|h| f64::from(2.0 * h))),
                ..Node::default()
            });
        }
        roots.push(body_node);

        let mut translations = Vec::with_capacity(motion.frames.len() * 3);
        let mut rotations = Vec::with_capacity(motion.frames.len() * 4);
        let mut previous = [0.0f32, 0.0, 0.0, 1.0];
        for frame in &motion.frames {
            let (t, mut r) = frame[b];
            // q and −q are the same rotation; keep consecutive keys on one side, so that the
            // viewer's interpolation takes the short way.
            if r.iter().zip(previous).map(|(a, b)| a * b).sum::<f32>() < 0.0 {
                r = r.map(|x| -x);
            }
            previous = r;
            translations.extend_from_slice(&t);
            rotations.extend_from_slice(&r);
        }
        let tr = buffer.add_f32(&translations, Kind::Vec3, None, false);
        let rot = buffer.add_f32(&rotations, Kind::Vec4, None, false);
        for (output, path) in [(tr, "translation"), (rot, "rotation")] {
            samplers.push(Sampler {
                input: times,
                output,
                interpolation: "LINEAR",
            });
            channels.push(Channel {
                sampler: samplers.len() - 1,
                target: Target {
                    node: body_node,
                    path,
                },
            });
        }
    }

    let material = |name, base_color_factor, roughness_factor| Material {
        name,
        pbr_metallic_roughness: Pbr {
            base_color_factor,
            metallic_factor: 0.0,
            roughness_factor,
        },
    };
    let document = Document {
        asset: Asset {
            version: "2.0",
            generator: concat!("modbots ", env!("CARGO_PKG_VERSION")),
        },
        scene: 0,
        scenes: vec![Scene {
            name: "episode",
            nodes: roots,
        }],
        nodes,
        meshes,
        materials: vec![
            material("module", [0.93, 0.55, 0.16, 1.0], 0.7),
            material("floor", [0.55, 0.57, 0.6, 1.0], 1.0),
        ],
        animations: vec![Animation {
            name: "episode",
            samplers,
            channels,
        }],
        buffers: vec![BufferInfo {
            byte_length: buffer.bytes.len(),
        }],
        buffer_views: buffer.views,
        accessors: buffer.accessors,
    };

    // Through a JSON value: its keys come out sorted, and its numbers as f64, as this file has
    // always been written.
    let value = serde_json::to_value(&document).expect("glTF JSON serializes");
    let mut text = serde_json::to_vec(&value).expect("glTF JSON serializes");
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let mut bin = buffer.bytes;
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}
