//! The robot controllers at run time: wiring, forcing rules, state, and `activate`.

use modbots_common::body::InitialBody;
use modbots_common::controller::ctrnn::CtrnnUpdate;
use modbots_common::controller::robot::{CENTRAL_MODULES, ModuleAction, RobotController};
use modbots_common::presets::ControllerKind;
use modbots_common::rng::{Rng, Stream};
use modbots_common::sensor_csv::{SensorTable, activate};
use modbots_common::{EvalSettings, Genome};
use serde_json::{Value, json};

fn chain(n: usize, payload: impl Fn(usize) -> Value) -> Value {
    let modules: Vec<Value> = (0..n)
        .map(|i| {
            let mut m = json!({"angle": 0, "children": [if i + 1 < n { json!(i + 1) } else { Value::Null }, null, null]});
            if let Value::Object(extra) = payload(i) {
                m.as_object_mut().unwrap().extend(extra);
            }
            m
        })
        .collect();
    json!({"modules": modules})
}

/// A 3-1 network (no hidden nodes) whose output is tanh(2.5·w·x_pin) through one connection.
fn probe(pin: i64, w: f64, outputs: usize) -> Value {
    let nodes: Vec<Value> = (0..outputs)
        .map(|k| json!({"key": k, "bias": 0.0, "response": 1.0, "activation": "tanh", "aggregation": "sum"}))
        .collect();
    json!({"nodes": nodes, "connections": [{"source": pin, "target": 0, "weight": w, "enabled": true}]})
}

fn run(
    g: &Genome,
    settings: &EvalSettings,
    sensors: &[[f64; 3]],
    calls: usize,
) -> Vec<Vec<ModuleAction>> {
    let mut c = RobotController::new(g, settings);
    let zero = ModuleAction {
        output: 0.0,
        action: 0.0,
    };
    (0..calls)
        .map(|_| {
            let mut out = vec![zero; sensors.len()];
            c.step(sensors, &mut out);
            out
        })
        .collect()
}

fn corrected() -> EvalSettings {
    EvalSettings {
        ctrnn_update: CtrnnUpdate::Corrected,
        ..EvalSettings::default()
    }
}

#[test]
fn the_root_is_never_actuated() {
    for kind in ControllerKind::ALL {
        for i in 0..20 {
            let g = Genome::random(
                kind,
                &InitialBody::default(),
                &mut Rng::new(8, Stream::Initial { individual: i }),
            );
            let sensors = vec![[0.5, -1.0, 2.0]; g.module_count()];
            for step in run(&g, &EvalSettings::default(), &sensors, 5) {
                assert_eq!(step[0].action, 0.0, "{kind}");
            }
        }
    }
}

#[test]
fn sine_follows_call_times() {
    let body = chain(
        2,
        |_| json!({"sine": {"amplitude": 2.0, "phase": 0.5, "offset": -0.25}}),
    );
    let g = Genome::from_json(
        &json!({"format_version": 1, "controller": {"type": "sine"}, "body": body}).to_string(),
    )
    .unwrap();
    let out = run(&g, &EvalSettings::default(), &[[0.0; 3]; 2], 3);
    for (j, step) in out.iter().enumerate() {
        let t = (j + 1) as f64 * 0.2;
        let want = 2.0 * libm::sin(2.0 * t + 0.5) - 0.25;
        assert_eq!(step[1].output, want);
        assert_eq!(step[1].action, want, "sine actions are not clipped");
        assert_eq!(step[0].output, want, "the root computes an output ...");
        assert_eq!(step[0].action, 0.0, "... which is forced to 0");
    }
}

#[test]
fn decentralized_modules_read_their_own_sensors() {
    // Module i's network reads its sensor (i % 3) with weight 0.4.
    let body = chain(
        4,
        |i| json!({"network": probe(-((i % 3) as i64) - 1, 0.4, 1)}),
    );
    let g = Genome::from_json(
        &json!({"format_version": 1, "controller": {"type": "decentralized"}, "body": body})
            .to_string(),
    )
    .unwrap();
    let sensors = [
        [0.1, 0.2, 0.3],
        [0.4, 0.5, 0.6],
        [0.7, 0.8, 0.9],
        [1.0, 1.1, 1.2],
    ];
    let lagged = run(&g, &EvalSettings::default(), &sensors, 2);
    let fixed = run(&g, &corrected(), &sensors, 1);
    for i in 1..4 {
        let want = libm::tanh(2.5 * (sensors[i][i % 3] * 0.4));
        assert_eq!(fixed[0][i].output, want);
        assert_eq!(
            lagged[0][i].output, 0.0,
            "neat 0.92: the first call returns 0"
        );
        assert_eq!(lagged[1][i].output, want, "neat 0.92: one call late");
    }
}

#[test]
fn copy_modules_share_parameters_but_not_state() {
    // A recurrent clone (self-loop on the output) so that state matters.
    let mut net = probe(-1, 0.9, 1);
    net["connections"]
        .as_array_mut()
        .unwrap()
        .push(json!({"source": 0, "target": 0, "weight": 0.8, "enabled": true}));
    let body = chain(3, |i| json!({"clone": if i == 2 { 1 } else { 0 }}));
    let g = Genome::from_json(
        &json!({"format_version": 1, "controller": {"type": "copy", "clones": [net.clone(), probe(-2, -0.7, 1)]}, "body": body}).to_string(),
    )
    .unwrap();
    let sensors = [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.5, 0.3, 0.0]];
    let out = run(&g, &corrected(), &sensors, 4);
    // Module 0 (root) and module 1 share clone 0 but see different inputs.
    assert_ne!(out[3][0].output, out[3][1].output);
    // Module 2 runs clone 1: tanh(2.5 · -0.7 · 0.3).
    assert_eq!(out[0][2].output, libm::tanh(2.5 * (0.3 * -0.7)));
    // A second controller built from the same genome starts from fresh state.
    let again = run(&g, &corrected(), &sensors, 4);
    assert_eq!(out, again);
}

#[test]
fn centralized_binds_dfs_positions_0_to_14() {
    // Output 0 of the 45-45-15 network reads input pin for module 2's sensor 1 (slot 7).
    let mut net = probe(-8, 0.6, CENTRAL_MODULES);
    // Output 3 reads module 14's sensor 2 (slot 44, pin -45).
    net["connections"]
        .as_array_mut()
        .unwrap()
        .push(json!({"source": -45, "target": 3, "weight": -0.5, "enabled": true}));
    let body = chain(18, |_| json!({}));
    let g = Genome::from_json(&json!({"format_version": 1, "controller": {"type": "centralized", "network": net}, "body": body}).to_string()).unwrap();
    let mut sensors = vec![[0.0; 3]; 18];
    sensors[2][1] = 0.8;
    sensors[14][2] = 1.5;
    sensors[16] = [9.0, 9.0, 9.0]; // beyond index 14: unused
    let out = run(&g, &corrected(), &sensors, 1);
    assert_eq!(out[0][0].output, libm::tanh(2.5 * (0.8 * 0.6)));
    assert_eq!(
        out[0][0].action, 0.0,
        "output 0 drives the root: forced to 0"
    );
    assert_eq!(out[0][3].output, libm::tanh(2.5 * (1.5 * -0.5)));
    assert_eq!(out[0][3].action, out[0][3].output);
    for (m, a) in out[0].iter().enumerate().skip(CENTRAL_MODULES) {
        assert_eq!(
            *a,
            ModuleAction {
                output: 0.0,
                action: 0.0
            },
            "module {m}"
        );
    }
}

#[test]
fn activate_reads_csv_and_missing_rows_are_zero() {
    let body = chain(
        3,
        |i| json!({"network": probe(-1, 0.5, 1), "angle": 90 * (i % 4)}),
    );
    let g = Genome::from_json(
        &json!({"format_version": 1, "controller": {"type": "decentralized"}, "body": body})
            .to_string(),
    )
    .unwrap();
    let csv = "step,module,sensor_0,sensor_1,sensor_2\n0,1,5,5,5\n1,1,0.5,0,0\n2,2,-1,0,0\n";
    let table = SensorTable::parse(csv).unwrap();
    assert_eq!(table.last_step(), 2);
    let text = activate(&g, &corrected(), &table, 2).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "step,module,output,action");
    assert_eq!(lines.len(), 1 + 2 * 3);
    let row = |s: usize, m: usize| lines[1 + (s - 1) * 3 + m];
    assert_eq!(
        row(1, 1),
        format!(
            "1,1,{:?},{:?}",
            libm::tanh(1.25 * 0.5),
            libm::tanh(1.25 * 0.5)
        )
    );
    assert_eq!(row(1, 2), "1,2,0.0,0.0", "no row: sensors read 0");
    assert_eq!(
        row(2, 2),
        format!("2,2,{:?},{:?}", libm::tanh(-1.25), libm::tanh(-1.25))
    );
    assert!(
        row(2, 0).ends_with(",0.0"),
        "root action forced to 0: {}",
        row(2, 0)
    );

    for (bad, needle) in [
        ("step,module,sensor_0,sensor_1\n", "sensor_2"),
        (
            "step,module,sensor_0,sensor_1,sensor_2\n1,0,a,0,0\n",
            "line 2: sensor_0",
        ),
        (
            "step,module,sensor_0,sensor_1,sensor_2\n1,0,0,0\n",
            "line 2: 4 fields",
        ),
        (
            "step,module,sensor_0,sensor_1,sensor_2\n1,0,0,0,0\n1,0,0,0,0\n",
            "second row",
        ),
        (
            "step,module,sensor_0,sensor_1,sensor_2\n1,x,0,0,0\n",
            "module",
        ),
        (
            "step,module,sensor_0,sensor_1,sensor_2\n1,0,NaN,0,0\n",
            "finite",
        ),
    ] {
        let err = SensorTable::parse(bad).unwrap_err();
        assert!(err.contains(needle), "{bad:?}: {err}");
    }
    let far = SensorTable::parse("step,module,sensor_0,sensor_1,sensor_2\n1,7,0,0,0\n").unwrap();
    assert!(
        activate(&g, &corrected(), &far, 1)
            .unwrap_err()
            .contains("module 7")
    );
}
