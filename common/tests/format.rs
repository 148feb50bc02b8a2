//! The JSON genome format: round trips and every validation error, each naming its path.

use modbots_common::body::InitialBody;
use modbots_common::format::GenomeJson;
use modbots_common::presets::ControllerKind;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{Genome, MutationRates};
use serde_json::{Value, json};

fn random(kind: ControllerKind, i: u64) -> Genome {
    Genome::random(
        kind,
        &InitialBody::default(),
        &mut Rng::new(42, Stream::Initial { individual: i }),
    )
}

/// A genome with at least `n` modules (so paths like modules[2] exist).
fn big(kind: ControllerKind) -> Value {
    let g = (0..)
        .map(|i| random(kind, i))
        .find(|g| g.module_count() >= 4)
        .unwrap();
    serde_json::from_str(&g.to_json()).unwrap()
}

/// Decoding `v` fails with an error at `path` whose reason contains `needle`.
fn rejects(v: &Value, path: &str, needle: &str) {
    let err = Genome::from_json(&v.to_string()).expect_err("invalid genome accepted");
    assert!(
        err.errors
            .iter()
            .any(|e| e.path == path && e.reason.contains(needle)),
        "expected an error at {path:?} containing {needle:?}, got:\n{err}"
    );
}

#[test]
fn round_trip_for_every_controller() {
    for kind in ControllerKind::ALL {
        for i in 0..20 {
            let mut g = random(kind, i);
            let rates = MutationRates::paper(kind);
            for generation in 0..3 {
                let mut rng = Rng::new(
                    1,
                    Stream::Mutation {
                        generation,
                        individual: i,
                    },
                );
                modbots_common::mutation::mutate(&mut g, &rates, &mut rng);
            }
            let text = g.to_json();
            let back = Genome::from_json(&text).unwrap();
            assert_eq!(back, g);
            assert_eq!(back.to_json(), text, "serialization is canonical");
            // Printed from a borrowed view of the genome: the same text as the typed document.
            let document: GenomeJson = serde_json::from_str(&text).unwrap();
            assert!(
                serde_json::to_string(&document).unwrap() == text,
                "{kind} genome {i} prints otherwise than its document"
            );
            assert_eq!(Genome::from_json(&g.to_json_pretty()).unwrap(), g);
        }
    }
}

/// Tools can count modules without knowing the rest: every module object, and nothing else,
/// has an `angle`; every network object, and nothing else, has `nodes` and `connections`.
#[test]
fn angle_and_network_fields_are_unambiguous() {
    fn walk(v: &Value, angles: &mut usize, networks: &mut usize) {
        match v {
            Value::Object(m) => {
                *angles += usize::from(m.contains_key("angle"));
                let has_nodes = m.contains_key("nodes");
                let has_conns = m.contains_key("connections");
                if has_nodes || has_conns {
                    assert!(
                        has_nodes && has_conns && m.len() == 2,
                        "a network holds exactly nodes and connections"
                    );
                    *networks += 1;
                }
                m.values().for_each(|x| walk(x, angles, networks));
            }
            Value::Array(a) => a.iter().for_each(|x| walk(x, angles, networks)),
            _ => {}
        }
    }
    for kind in ControllerKind::ALL {
        let g = random(kind, 3);
        let v: Value = serde_json::from_str(&g.to_json()).unwrap();
        let (mut angles, mut networks) = (0, 0);
        walk(&v, &mut angles, &mut networks);
        assert_eq!(angles, g.module_count(), "{kind}");
        let expected = match kind {
            ControllerKind::Sine => 0,
            ControllerKind::Decentralized => g.module_count(),
            ControllerKind::Copy => 2,
            ControllerKind::Centralized => 1,
        };
        assert_eq!(networks, expected, "{kind}");
    }
}

#[test]
fn decoding_errors_name_their_path() {
    let base = big(ControllerKind::Sine);

    let mut v = base.clone();
    v["body"]["modules"][2]["angle"] = json!(45);
    rejects(&v, "body.modules[2].angle", "0, 90, 180 or 270");

    let mut v = base.clone();
    v["body"]["modules"][1]["colour"] = json!("red");
    rejects(&v, "body.modules[1].colour", "unknown field `colour`");

    let mut v = base.clone();
    v["surprise"] = json!(1);
    rejects(&v, "surprise", "unknown field `surprise`");

    let mut v = base.clone();
    v["controller"]["type"] = json!("hybrid");
    rejects(&v, "controller.type", "unknown variant `hybrid`");

    let mut v = base.clone();
    v["body"]["modules"][0]["sine"]["amplitude"] = json!("big");
    rejects(&v, "body.modules[0].sine.amplitude", "invalid type");

    // JSON has no NaN or infinity; an overflowing literal is rejected, not read as infinity.
    let text = base.to_string();
    let phase = base["body"]["modules"][0]["sine"]["phase"].to_string();
    let huge = text.replacen(&format!("\"phase\":{phase}"), "\"phase\":1e400", 1);
    assert_ne!(huge, text);
    let err = Genome::from_json(&huge).unwrap_err();
    assert!(
        err.to_string().contains("body.modules[0].sine.phase"),
        "{err}"
    );

    assert!(Genome::from_json("{\"format_version\": 1").is_err());

    // Trailing text after the document.
    let err = Genome::from_json(&format!("{base} x")).unwrap_err();
    assert!(err.to_string().contains("trailing"), "{err}");
}

#[test]
fn validation_errors_name_their_path() {
    let sine = big(ControllerKind::Sine);

    let mut v = sine.clone();
    v["format_version"] = json!(7);
    rejects(&v, "format_version", "unsupported format version 7");

    let mut v = sine.clone();
    v["body"]["modules"][1]["children"] = json!([null, null]);
    rejects(&v, "body.modules[1].children", "exactly 3 slots");

    let mut v = sine.clone();
    v["body"]["modules"][0]["children"][2] = json!(99);
    rejects(
        &v,
        "body.modules[0].children[2]",
        "module 99 does not exist",
    );

    // A child listed out of depth-first pre-order.
    let mut v = sine.clone();
    let kids = v["body"]["modules"][0]["children"].clone();
    let first = kids
        .as_array()
        .unwrap()
        .iter()
        .position(|c| !c.is_null())
        .unwrap();
    v["body"]["modules"][0]["children"][first] = json!(2);
    rejects(
        &v,
        &format!("body.modules[0].children[{first}]"),
        "expected module 1",
    );

    // A module nobody points to.
    let mut v = sine.clone();
    let modules = v["body"]["modules"].as_array_mut().unwrap();
    let mut extra = modules[0].clone();
    extra["children"] = json!([null, null, null]);
    modules.push(extra);
    let n = modules.len() - 1;
    rejects(
        &v,
        &format!("body.modules[{n}]"),
        "not reachable from the root",
    );

    // Sharing a child (not a tree).
    let v = json!({"format_version": 1, "controller": {"type": "centralized", "network": big(ControllerKind::Centralized)["controller"]["network"]},
        "body": {"modules": [{"angle": 0, "children": [1, 1, null]}, {"angle": 0, "children": [null, null, null]}]}});
    rejects(&v, "body.modules[0].children[1]", "expected module 2");

    let mut v = sine.clone();
    v["body"]["modules"] = json!([]);
    rejects(&v, "body.modules", "at least its root");

    // More than 50 modules (a chain through the top slots).
    let mut v = sine.clone();
    let template = v["body"]["modules"][0].clone();
    let chain: Vec<Value> = (0..51)
        .map(|i| {
            let mut m = template.clone();
            m["children"] = json!([if i < 50 { json!(i + 1) } else { Value::Null }, null, null]);
            m
        })
        .collect();
    v["body"]["modules"] = Value::Array(chain);
    rejects(&v, "body.modules", "51 modules exceed the cap of 50");

    let mut v = sine.clone();
    v["body"]["modules"][1]["sine"]["amplitude"] = json!(3.5);
    rejects(&v, "body.modules[1].sine.amplitude", "[0, 3]");
    let mut v = sine.clone();
    v["body"]["modules"][1]["sine"]["offset"] = json!(-1.01);
    rejects(&v, "body.modules[1].sine.offset", "[-1, 1]");

    let mut v = sine.clone();
    v["body"]["modules"][2]
        .as_object_mut()
        .unwrap()
        .remove("sine");
    rejects(&v, "body.modules[2].sine", "missing");
    let mut v = sine.clone();
    v["body"]["modules"][2]["clone"] = json!(0);
    rejects(&v, "body.modules[2].clone", "a sine module has no clone");
    let mut v = sine.clone();
    v["controller"]["network"] = big(ControllerKind::Centralized)["controller"]["network"].clone();
    rejects(
        &v,
        "controller",
        "neither controller.clones nor controller.network",
    );
}

#[test]
fn network_validation_errors_name_their_path() {
    let dec = big(ControllerKind::Decentralized);
    let net = "body.modules[1].network";

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["connections"][0]["target"] = json!(17);
    rejects(
        &v,
        &format!("{net}.connections[0].target"),
        "node 17 does not exist",
    );

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["connections"][0]["source"] = json!(-4);
    rejects(
        &v,
        &format!("{net}.connections[0].source"),
        "input pin -4 does not exist",
    );

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["connections"][0]["target"] = json!(-1);
    rejects(
        &v,
        &format!("{net}.connections[0].target"),
        "cannot be a target",
    );

    let mut v = dec.clone();
    let c0 = v["body"]["modules"][1]["network"]["connections"][0].clone();
    v["body"]["modules"][1]["network"]["connections"]
        .as_array_mut()
        .unwrap()
        .push(c0);
    rejects(
        &v,
        &format!("{net}.connections[16]"),
        "duplicate connection",
    );

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["nodes"][0]["key"] = json!(9);
    rejects(&v, &format!("{net}.nodes"), "output node 0 is missing");

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["nodes"][2]["key"] = json!(-5);
    rejects(&v, &format!("{net}.nodes[2].key"), "got -5");

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["connections"][0]["source"] = json!(42);
    rejects(
        &v,
        &format!("{net}.connections[0].source"),
        "node 42 does not exist",
    );

    let mut v = dec.clone();
    v["body"]["modules"][2]
        .as_object_mut()
        .unwrap()
        .remove("network");
    rejects(&v, "body.modules[2].network", "missing");

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["nodes"][2]["key"] = json!(1);
    rejects(&v, &format!("{net}.nodes[2].key"), "duplicate node key 1");

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["nodes"][1]["response"] = json!(2.0);
    rejects(&v, &format!("{net}.nodes[1].response"), "[-1.5, 1.5]");

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["connections"][3]["weight"] = json!(-1.5);
    rejects(&v, &format!("{net}.connections[3].weight"), "[-1, 1]");

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["nodes"][0]["activation"] = json!("relu");
    rejects(
        &v,
        &format!("{net}.nodes[0].activation"),
        "unknown variant `relu`",
    );

    let mut v = dec.clone();
    v["body"]["modules"][1]["network"]["bias"] = json!(0);
    rejects(&v, &format!("{net}.bias"), "unknown field `bias`");

    // Centralized: the 45-45-15 shape.
    let mut v = big(ControllerKind::Centralized);
    v["controller"]["network"]["connections"][0]["source"] = json!(-46);
    rejects(
        &v,
        "controller.network.connections[0].source",
        "pin -46 does not exist",
    );
    let mut v = big(ControllerKind::Centralized);
    v["controller"].as_object_mut().unwrap().remove("network");
    rejects(&v, "controller", "has controller.network");

    // Copy: two clones, indices 0 or 1.
    let mut v = big(ControllerKind::Copy);
    v["body"]["modules"][0]["clone"] = json!(2);
    rejects(&v, "body.modules[0].clone", "must be 0 or 1");
    let mut v = big(ControllerKind::Copy);
    v["controller"]["clones"].as_array_mut().unwrap().pop();
    rejects(&v, "controller.clones", "exactly 2 networks");
    let mut v = big(ControllerKind::Copy);
    v["controller"]["network"] = v["controller"]["clones"][0].clone();
    rejects(
        &v,
        "controller",
        "has controller.clones (and no controller.network)",
    );
    let mut v = big(ControllerKind::Copy);
    v["controller"]["clones"][1]["nodes"][0]["bias"] = json!(1.5);
    rejects(&v, "controller.clones[1].nodes[0].bias", "[-1, 1]");
}

/// Documents one after another, pretty or not, and JSON lines with bad lines anywhere.
#[test]
fn decode_documents_splits_any_layout() {
    use modbots_common::format::decode_documents;
    let a = random(ControllerKind::Sine, 1);
    let b = random(ControllerKind::Copy, 2);
    let pretty = format!("{}\n{}\n", a.to_json_pretty(), b.to_json_pretty());
    let docs = decode_documents(&pretty);
    assert_eq!(docs.len(), 2);
    assert_eq!(docs[0].as_ref().unwrap(), &a);
    assert_eq!(docs[1].as_ref().unwrap(), &b);

    // JSON lines whose first line is broken: the other lines still decode.
    let lines = format!(
        "{{\"format_version\": 1\n{}\n\n{}\n",
        a.to_json(),
        b.to_json()
    );
    let docs = decode_documents(&lines);
    assert_eq!(docs.len(), 3);
    assert!(docs[0].is_err() && docs[1].is_ok() && docs[2].is_ok());

    // A duplicate field is an error in every layout.
    let dup = a.to_json().replacen(
        "\"format_version\":1",
        "\"format_version\":1,\"format_version\":1",
        1,
    );
    assert!(decode_documents(&dup)[0].is_err());
    assert!(decode_documents(&format!("{dup}\n{}", b.to_json()))[0].is_err());

    // A pretty document cut short: the complete ones before it, then the error.
    let cut = format!("{}\n{{\n  \"format_version\": 1,", a.to_json_pretty());
    let docs = decode_documents(&cut);
    assert_eq!(docs.len(), 2);
    assert!(
        docs[0].is_ok()
            && docs[1]
                .as_ref()
                .unwrap_err()
                .to_string()
                .contains("invalid JSON")
    );
    assert!(decode_documents("  \n").is_empty());
}
