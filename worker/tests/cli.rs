//! `modbots-worker settings`: the evaluation settings as flags, files and presets resolve them;
//! `eval` and `bench` refuse model versions and body sizes they cannot give, by name.

use std::process::Command;

fn worker(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_modbots-worker"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

#[test]
fn settings_resolve_from_presets_files_and_flags() {
    let (code, text, _) = worker(&["settings"]);
    assert_eq!(code, Some(0));
    assert!(
        text.contains("controller_steps = 100") && text.contains("ctrnn_update = \"neat-0.92\""),
        "{text}"
    );

    let (_, text, _) = worker(&["settings", "--eval-preset", "original-timing"]);
    assert!(
        text.contains("controller_steps = 90") && text.contains("end_at_last_call = true"),
        "{text}"
    );

    let dir = std::env::temp_dir().join(format!("modbots-worker-settings-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("s.toml");
    std::fs::write(&file, "[eval]\nsettle_steps = 4\nearly_stop = false\n").unwrap();
    let f = file.to_str().unwrap();
    let (code, text, _) = worker(&["settings", "--settings", f, "--controller-steps", "7"]);
    assert_eq!(code, Some(0));
    assert!(
        text.contains("settle_steps = 4")
            && text.contains("early_stop = false")
            && text.contains("controller_steps = 7")
    );

    // The printed form is itself a valid settings file.
    std::fs::write(&file, &text).unwrap();
    let (_, again, _) = worker(&["settings", "--settings", f]);
    assert_eq!(again, text);

    std::fs::write(&file, "[eval]\nsettle = 4\n").unwrap();
    let (code, _, err) = worker(&["settings", "--settings", f]);
    assert_eq!(code, Some(2));
    assert!(err.contains("settle"), "{err}");
    let (code, _, err) = worker(&["settings", "--physics-step", "-0.1"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("eval.physics_step"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unknown_model_versions_and_body_sizes_are_refused_by_name() {
    let (code, _, err) = worker(&["bench", "--count", "1", "--model-version", "9"]);
    assert_eq!(code, Some(2), "{err}");
    let known: Vec<String> = modbots_worker::model::simulated_versions()
        .map(|v| v.0.to_string())
        .collect();
    let said = format!(
        "--model-version 9: this build simulates model versions {}",
        known.join(", ")
    );
    assert!(err.contains(&said), "{said:?} in {err}");
    let (code, _, err) = worker(&["bench", "--count", "1", "--modules", "2"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--modules 2: the initial distribution draws bodies of at least 3 modules"),
        "{err}"
    );
    let (code, _, err) = worker(&["bench", "--count", "1", "--modules", "0"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--modules 0: the initial distribution draws bodies of at least 3 modules"),
        "{err}"
    );
    let (code, _, err) = worker(&["bench", "--count", "1", "--modules", "51"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--modules at most 50"), "{err}");
    let (code, _, err) = worker(&["eval", "-", "--model-version", "0"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--model-version 0"), "{err}");
}
