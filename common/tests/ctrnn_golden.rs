//! The CTRNN against golden vectors written by neat-python 0.92 itself
//! (`tests/golden/neat092/generate.sh`; see its README for what each case covers).

use modbots_common::controller::ctrnn::{Ctrnn, CtrnnUpdate};
use modbots_common::controller::neat_genome::Network;
use serde::Deserialize;

#[derive(Deserialize)]
struct Golden {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    num_inputs: usize,
    num_outputs: usize,
    time_constant: f64,
    advance_time: f64,
    time_step: f64,
    network: Network,
    inputs: Vec<Vec<f64>>,
    outputs: Vec<Vec<f64>>,
}

fn golden() -> Golden {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/golden/neat092/ctrnn_golden.json"
    );
    let text = std::fs::read_to_string(path).expect("golden file (tests/golden/neat092)");
    serde_json::from_str(&text).expect("golden file parses")
}

/// Runs every case and returns (values compared, values bit-identical, largest difference and
/// where), failing on any difference above 1e-12 within the first `steps` calls of a case.
fn compare(platform_math: bool, steps: usize) -> (usize, usize, f64, String) {
    let g = golden();
    assert!(
        g.cases.len() >= 40,
        "golden file has only {} cases",
        g.cases.len()
    );
    let (mut values, mut exact, mut worst, mut at) = (0, 0, 0.0f64, String::new());
    for case in &g.cases {
        let net = Ctrnn::new(
            &case.network,
            case.num_inputs,
            case.num_outputs,
            CtrnnUpdate::Neat092,
        )
        .with_time_constant(case.time_constant);
        let mut net = if platform_math {
            net.with_platform_math()
        } else {
            net
        };
        assert_eq!(case.inputs.len(), case.outputs.len(), "{}", case.name);
        for (k, (x, want)) in case
            .inputs
            .iter()
            .zip(&case.outputs)
            .enumerate()
            .take(steps)
        {
            let got = net.advance(x, case.advance_time, case.time_step);
            assert_eq!(got.len(), want.len(), "{}: output count", case.name);
            for (j, (&a, &b)) in got.iter().zip(want).enumerate() {
                let err = (a - b).abs();
                assert!(
                    err <= 1e-12,
                    "{} call {} output {j}: modbots {a:?}, neat-python 0.92 {b:?}",
                    case.name,
                    k + 1
                );
                values += 1;
                exact += usize::from(a.to_bits() == b.to_bits());
                if err > worst {
                    (worst, at) = (err, format!("{} call {}", case.name, k + 1));
                }
            }
        }
    }
    (values, exact, worst, at)
}

/// The algorithm is neat-python 0.92's, operation for operation: with the same math library
/// as the Python that wrote the file (the platform's), every output of every case and every
/// call agrees within 1e-12 (on the machines this project runs on: bit for bit).
#[test]
fn neat_092_golden_vectors_with_platform_math() {
    let (values, exact, worst, at) = compare(true, usize::MAX);
    eprintln!(
        "platform math: {values} outputs, {exact} bit-identical, largest difference {worst:e} {at}"
    );
}

/// With `libm`, which evaluations use for cross-machine reproducibility, transcendental results
/// may differ from the C library's in the last bit. Over one controller episode (100 calls)
/// every output stays within 1e-12. (Beyond it, one deliberately chaotic case, a sin self-loop
/// with a loop gain above 4, amplifies those last-bit differences past 1e-12 by call 105.)
#[test]
fn neat_092_golden_vectors_with_libm_over_an_episode() {
    let (values, exact, worst, at) = compare(false, 100);
    eprintln!("libm: {values} outputs, {exact} bit-identical, largest difference {worst:e} {at}");
}

/// The corrected update differs from 0.92 by the lag when Δt = τ: its output at call k equals
/// 0.92's at call k + 1 up to rounding (the leak term of 0.92 reads another state, so the last
/// bits differ). Checked on the initial networks (`fresh_*`), whose small responses make them
/// contractive, so rounding differences cannot grow; chaotic mutated cases amplify them.
#[test]
fn corrected_update_removes_the_lag() {
    let g = golden();
    let fresh = g.cases.iter().filter(|c| c.name.starts_with("fresh_"));
    let mut checked = 0;
    for case in fresh {
        checked += 1;
        let mut net = Ctrnn::new(
            &case.network,
            case.num_inputs,
            case.num_outputs,
            CtrnnUpdate::Corrected,
        )
        .with_platform_math();
        for (k, x) in case.inputs.iter().enumerate().take(case.inputs.len() - 1) {
            let got = net.advance(x, case.advance_time, case.time_step).to_vec();
            for (a, b) in got.iter().zip(&case.outputs[k + 1]) {
                assert!((a - b).abs() <= 1e-12, "{} step {k}: {a} vs {b}", case.name);
            }
        }
    }
    assert!(checked >= 8, "only {checked} fresh cases");
}
