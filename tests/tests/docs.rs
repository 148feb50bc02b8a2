//! The documentation's examples are real: every genome example in `docs/genome.md` validates
//! with the built `modbots`, and its JSON Schema parses.

use modbots_tests::{run, stderr, stdout};

/// The fenced ```json block after each `<!-- marker -->` comment.
fn blocks(doc: &str, marker: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut rest = doc;
    while let Some(i) = rest.find(&format!("<!-- {marker}")) {
        let after = &rest[i..];
        let name = after[4..after.find("-->").unwrap()].trim().to_string();
        let start = after.find("```json\n").unwrap() + "```json\n".len();
        let len = after[start..].find("\n```").unwrap();
        out.push((name, after[start..start + len].to_string()));
        rest = &after[start + len..];
    }
    out
}

#[test]
fn genome_examples_validate() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/genome.md");
    let doc = std::fs::read_to_string(path).unwrap();
    let examples = blocks(&doc, "example:");
    let names: Vec<&str> = examples.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "example: sine",
            "example: decentralized",
            "example: copy",
            "example: centralized"
        ]
    );
    for (name, json) in &examples {
        let out = run("modbots", &["genome", "validate", "-"], Some(json));
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        let controller = name.trim_start_matches("example: ");
        assert!(
            stdout(&out).contains(&format!("controller {controller}")),
            "{name}"
        );
    }
    let schema = blocks(&doc, "schema");
    assert_eq!(schema.len(), 1);
    let v: serde_json::Value = serde_json::from_str(&schema[0].1).expect("schema is JSON");
    assert_eq!(v["properties"]["format_version"]["const"], 1);
}
