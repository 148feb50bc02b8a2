//! The golden evaluations (`tests/golden/evaluations.json`) hold in this build: every result
//! bit for bit, under the recorded model version, and the record covers what it must. So do
//! model version 1's (`tests/golden/evaluations-v1.json`), which this build still simulates.
//! The tests crate checks the same records with a release binary, so debug and release builds
//! agree.

use modbots_worker::golden::{check, coverage, read};
use std::path::Path;

fn record() -> &'static Path {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/golden/evaluations.json"
    ))
}

fn record_v1() -> &'static Path {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/golden/evaluations-v1.json"
    ))
}

#[test]
fn the_record_covers_every_controller_preset_and_kind_of_body() {
    let golden = read(record()).unwrap();
    let missing = coverage(&golden);
    assert!(missing.is_empty(), "the record lacks: {missing:?}");
    assert_eq!(
        golden.model_version,
        modbots_common::MODEL_VERSION,
        "the record was made under another model version: regenerate it with `modbots-worker golden --write` after bumping MODEL_VERSION"
    );
}

#[test]
fn this_build_reproduces_every_golden_evaluation_bit_for_bit() {
    let (n, version) = check(record(), 2).unwrap_or_else(|e| panic!("{e}"));
    assert!(n >= 48, "only {n} cases");
    assert_eq!(version, modbots_common::ModelVersion::CURRENT);
}

/// Model version 1's record, made by the last build of that version, is still reproduced by
/// this one, and differs from the model's in (almost) every fitness: the versions are
/// different models, and a store of one is never resumed by the other.
#[test]
fn this_build_reproduces_model_version_1_and_it_is_another_model() {
    let (n, version) = check(record_v1(), 2).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        (n, version),
        (
            read(record()).unwrap().cases.len(),
            modbots_common::ModelVersion(1)
        )
    );
    let (v1, v2) = (read(record_v1()).unwrap(), read(record()).unwrap());
    assert!(coverage(&v1).is_empty());
    let moved = v1
        .cases
        .iter()
        .zip(&v2.cases)
        .filter(|(a, b)| a.fitness_bits != b.fitness_bits)
        .count();
    let with_fitness = v1.cases.iter().filter(|c| c.fitness.is_some()).count();
    assert!(
        moved * 10 >= with_fitness * 9,
        "only {moved} of {with_fitness} fitnesses differ between model versions 1 and 2"
    );
}

#[test]
fn the_generator_refuses_changed_results_under_the_same_version() {
    let dir = std::env::temp_dir().join(format!("modbots-golden-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("evaluations.json");
    let mut golden = read(record()).unwrap();
    // A record whose first fitness differs in its last bit, as a changed model would give.
    let first = golden
        .cases
        .iter_mut()
        .find(|c| c.fitness.is_some())
        .unwrap();
    let f = f64::from_bits(first.fitness.unwrap().to_bits() ^ 1);
    first.fitness = Some(f);
    first.fitness_bits = Some(format!("{:016x}", f.to_bits()));
    let tampered = serde_json::to_string_pretty(&golden).unwrap();
    std::fs::write(&path, &tampered).unwrap();
    let refused = modbots_worker::golden::write(&path, 2).unwrap_err();
    assert!(
        refused.contains("needs a new model version") && refused.contains("Nothing written"),
        "{refused}"
    );
    assert_eq!(std::fs::read_to_string(&path).unwrap(), tampered);
    // Under an older version the same file is simply replaced.
    golden.model_version = modbots_common::MODEL_VERSION - 1;
    std::fs::write(&path, serde_json::to_string_pretty(&golden).unwrap()).unwrap();
    modbots_worker::golden::write(&path, 2).unwrap();
    assert_eq!(read(&path).unwrap(), read(record()).unwrap());
    std::fs::remove_dir_all(dir).unwrap();
}
