//! An episode as an animated glTF 2.0 binary (`.glb`): every collider box of the robot, the floor,
//! and one animation that moves each rigid body at every physics step (50 Hz). Opens in any
//! glTF viewer (Blender, three.js, the Khronos sample viewer). Written by hand against the
//! glTF 2.0 specification: one buffer, a unit cube mesh scaled per box, LINEAR samplers.

use modbots_worker::motion::Motion;
use modbots_worker::prune::FLOOR_Y;
use serde_json::{Value, json};

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;

/// The binary buffer and the JSON views and accessors into it.
#[derive(Default)]
struct Buffer {
    bytes: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Buffer {
    /// Appends `data` as a new view and accessor; returns the accessor's index.
    fn add_f32(&mut self, data: &[f32], kind: &str, target: Option<u32>, bounds: bool) -> usize {
        let width = match kind {
            "SCALAR" => 1,
            "VEC3" => 3,
            "VEC4" => 4,
            _ => unreachable!("accessor type {kind}"),
        };
        let offset = self.bytes.len();
        for v in data {
            self.bytes.extend_from_slice(&v.to_le_bytes());
        }
        let mut view = json!({"buffer": 0, "byteOffset": offset, "byteLength": data.len() * 4});
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.views.push(view);
        let mut accessor = json!({
            "bufferView": self.views.len() - 1,
            "componentType": FLOAT,
            "count": data.len() / width,
            "type": kind,
        });
        if bounds {
            let (mut lo, mut hi) = (vec![f32::INFINITY; width], vec![f32::NEG_INFINITY; width]);
            for chunk in data.chunks(width) {
                for (i, &v) in chunk.iter().enumerate() {
                    lo[i] = lo[i].min(v);
                    hi[i] = hi[i].max(v);
                }
            }
            accessor["min"] = json!(lo);
            accessor["max"] = json!(hi);
        }
        self.accessors.push(accessor);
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
        self.views.push(json!({"buffer": 0, "byteOffset": offset, "byteLength": data.len() * 2, "target": ELEMENT_ARRAY_BUFFER}));
        self.accessors.push(json!({
            "bufferView": self.views.len() - 1,
            "componentType": UNSIGNED_SHORT,
            "count": data.len(),
            "type": "SCALAR",
        }));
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
    let positions = buffer.add_f32(&pos, "VEC3", Some(ARRAY_BUFFER), true);
    let normals = buffer.add_f32(&nor, "VEC3", Some(ARRAY_BUFFER), false);
    let indices = buffer.add_indices(&idx);
    let times = buffer.add_f32(&motion.times, "SCALAR", None, true);

    let primitive = |material: usize| json!({"attributes": {"POSITION": positions, "NORMAL": normals}, "indices": indices, "material": material});
    let meshes = json!([
        {"name": "module box", "primitives": [primitive(0)]},
        {"name": "floor", "primitives": [primitive(1)]},
    ]);

    // Node 0: the floor, a thin slab whose top is the floor plane.
    let mut nodes = vec![json!({
        "name": "floor",
        "mesh": 1,
        "translation": [0.0, FLOOR_Y as f32 - 0.05, 0.0],
        "scale": [60.0, 0.1, 60.0],
    })];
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
        nodes.push(json!({
            "name": if b == 0 { "root proximal".to_string() } else { format!("body {b}") },
            "translation": t0,
            "rotation": r0,
            "children": (first_box..first_box + boxes.len()).collect::<Vec<_>>(),
        }));
        for bx in boxes {
            nodes.push(json!({
                "mesh": 0,
                "translation": bx.translation,
                "rotation": bx.rotation,
                "scale": bx.half.map(|h| 2.0 * h),
            }));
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
        let tr = buffer.add_f32(&translations, "VEC3", None, false);
        let rot = buffer.add_f32(&rotations, "VEC4", None, false);
        for (output, path) in [(tr, "translation"), (rot, "rotation")] {
            samplers.push(json!({"input": times, "output": output, "interpolation": "LINEAR"}));
            channels.push(
                json!({"sampler": samplers.len() - 1, "target": {"node": body_node, "path": path}}),
            );
        }
    }

    let document = json!({
        "asset": {"version": "2.0", "generator": concat!("modbots ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"name": "episode", "nodes": roots}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": [
            {"name": "module", "pbrMetallicRoughness": {"baseColorFactor": [0.93, 0.55, 0.16, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.7}},
            {"name": "floor", "pbrMetallicRoughness": {"baseColorFactor": [0.55, 0.57, 0.6, 1.0], "metallicFactor": 0.0, "roughnessFactor": 1.0}},
        ],
        "animations": [{"name": "episode", "samplers": samplers, "channels": channels}],
        "buffers": [{"byteLength": buffer.bytes.len()}],
        "bufferViews": buffer.views,
        "accessors": buffer.accessors,
    });

    let mut text = serde_json::to_vec(&document).expect("glTF JSON serializes");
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
