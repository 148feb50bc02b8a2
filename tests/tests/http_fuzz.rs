//! Random-input testing of the dashboard's HTTP endpoints (`modbots serve --http`): a fixed
//! number of structured random requests, well-formed HTTP whose values are hostile (unknown,
//! huge, encoded and traversing ids; numbers out of range and not numbers; bodies of the wrong
//! JSON shape, wrong types, huge or control-character strings, bad and huge TOML; foreign,
//! missing and forged Host, Origin, cookie and CSRF values; every method on every route). The
//! generator is seeded (`SEED`; the failing iteration is named), so a failure replays.
//!
//! What must hold: every request gets a well-formed answer; the server answers a plain request
//! after every 25 and at the end (no crash, no wedged server); no rejected request changes what
//! the service has stored (the experiments are the ones there before plus those whose submit was
//! answered 201, with the same names and configurations, and a finished experiment's generations
//! are the same after as before); and the log shows no panic.

use modbots_common::rng::{Rng, Stream};
use modbots_tests::http::{Request, Response, send, session};
use modbots_tests::{ServiceProcess, scratch_dir};
use std::time::{Duration, Instant};

const SEED: u64 = 29;
const ITERATIONS: u64 = 2000;

fn rng(iteration: u64) -> Rng {
    Rng::new(
        SEED,
        Stream::Mutation {
            generation: 1_000_001,
            individual: iteration,
        },
    )
}

fn hostile_text(r: &mut Rng) -> String {
    let long = "x".repeat(300_000);
    let pick = r.below(11);
    match pick {
        0 => String::new(),
        1 => "<script>alert(1)</script>".into(),
        2 => "\u{0}\u{7}\u{1b}[31m".into(),
        3 => "ü∂😀\u{202e}".into(),
        4 => long,
        5 => "../../etc/passwd".into(),
        6 => "exp-0001".into(),
        7 => "a b\tc".into(),
        8 => "'; DROP TABLE experiments; --".into(),
        9 => format!("{}", r.next_u64()),
        _ => "y".repeat(201),
    }
}

fn hostile_toml(r: &mut Rng) -> String {
    match r.below(10) {
        0 => "this is not toml".into(),
        1 => "controller = \"dragon\"\n".into(),
        2 => "controller = \"sine\"\npopulation = 1000000000\n".into(),
        3 => "controller = \"sine\"\npopulation = 3\n".into(),
        4 => format!(
            "controller = \"sine\"\nseed = {}\ngenerations = -1\n",
            r.next_u64()
        ),
        5 => "controller = \"sine\"\n[rates]\nbody = nan\n".into(),
        6 => format!("controller = \"sine\"\nnote = \"{}\"\n", "z".repeat(70_000)),
        7 => "[[[[".into(),
        8 => "controller = \"copy\"\npopulation = 4\ngenerations = 1\n".into(),
        _ => "controller = \"sine\"\nunknown = 1\n".into(),
    }
}

fn hostile_json(r: &mut Rng) -> String {
    use serde_json::json;
    let text = hostile_text(r);
    let toml = hostile_toml(r);
    match r.below(12) {
        10 | 11 => {
            // Accepted when the name is: a short valid experiment, half of the time.
            let toml = if r.chance(0.5) {
                "controller = \"sine\"\npopulation = 4\ngenerations = 1\n".to_string()
            } else {
                toml
            };
            json!({"request_id": format!("fuzz-{}", r.next_u64()), "name": text, "config_toml": toml})
                .to_string()
        }
        0 => String::new(),
        1 => "{".into(),
        2 => "[]".into(),
        3 => "null".into(),
        4 => json!({"request_id": text, "config_toml": toml}).to_string(),
        5 => json!({"request_id": "fuzz", "config_toml": 7}).to_string(),
        6 => json!({"request_id": "fuzz-w", "config_toml": toml, "weight": -1}).to_string(),
        7 => json!({"request_id": "fuzz-n", "name": text, "config_toml": toml, "weight": 1e40})
            .to_string(),
        8 => json!({"request_id": ["a"], "config_toml": {"controller": "sine"}, "extra": null})
            .to_string(),
        _ => format!(
            "{{\"request_id\": \"fuzz\", \"config_toml\": \"{}\"}}",
            "\\ud800"
        ),
    }
}

fn hostile_id(r: &mut Rng, known: &[String]) -> String {
    let pick = r.below(8);
    match pick {
        0 | 1 => known[r.below(known.len())].clone(),
        2 => "nope".into(),
        3 => "..%2F..%2Fexperiments.sqlite".into(),
        4 => "%00".into(),
        5 => "x".repeat(5000),
        6 => "%3Cscript%3E".into(),
        _ => "exp-99999999999999999999".into(),
    }
}

fn hostile_number(r: &mut Rng) -> String {
    let pick = r.below(8);
    match pick {
        0 => "0".into(),
        1 => "1".into(),
        2 => "-1".into(),
        3 => "18446744073709551616".into(),
        4 => "1e3".into(),
        5 => "%20".into(),
        6 => "NaN".into(),
        _ => format!("{}", r.next_u64()),
    }
}

/// One random request: (method, path, headers, body).
fn request(
    r: &mut Rng,
    address: &str,
    known: &[String],
    session: &(String, String),
) -> (String, String, Vec<(String, String)>, Option<String>) {
    let id = hostile_id(r, known);
    let q = |r: &mut Rng| {
        let mut parts = Vec::new();
        for name in ["generation", "individual", "from"] {
            if r.chance(0.5) {
                parts.push(format!("{name}={}", hostile_number(r)));
            }
        }
        if parts.is_empty() {
            String::new()
        } else {
            format!("?{}", parts.join("&"))
        }
    };
    let paths = [
        "/".to_string(),
        format!("/experiments/{id}"),
        "/workers".into(),
        "/submit".into(),
        format!("/viewer/{id}{}", q(r)),
        "/login".into(),
        "/logout".into(),
        "/api/experiments".into(),
        format!("/api/experiments/{id}"),
        format!("/api/experiments/{id}/cancel"),
        format!("/api/experiments/{id}/individual{}", q(r)),
        format!("/api/experiments/{id}/individual/body.svg{}", q(r)),
        format!("/api/experiments/{id}/individual/episode.glb{}", q(r)),
        format!("/api/experiments/{id}/events{}", q(r)),
        "/api/experiments".into(),
        "/api/experiments".into(),
        "/api/experiments".into(),
        "/api/experiments".into(),
        format!("/api/workers{}", q(r)),
        format!(
            "/assets/{}",
            [
                "app.js",
                "../Cargo.toml",
                "%2e%2e/guard.rs",
                "vendor/three/LICENSE",
                ""
            ][r.below(5)]
        ),
        "/api/../api/experiments".into(),
        "//api//experiments".into(),
    ];
    let path = paths[r.below(paths.len())].clone();
    let methods = ["GET", "POST", "PUT", "DELETE", "HEAD", "OPTIONS", "PATCH"];
    // GET and POST, the methods the routes take, four times as often as each other one.
    let method = methods[[0, 0, 0, 0, 1, 1, 1, 1, 2, 3, 4, 5, 6][r.below(13)]].to_string();
    let mut headers = Vec::new();
    // Most requests pass the guard, so that the handlers behind it see the hostile values.
    match r.below(20) {
        0 => headers.push(("host".to_string(), "evil.example".to_string())),
        1 => headers.push(("host".into(), format!("{address}.evil.example"))),
        _ => {}
    }
    match r.below(20) {
        0 => headers.push(("origin".into(), "http://evil.example".into())),
        1 => headers.push(("origin".into(), "null".into())),
        2..=9 => headers.push(("origin".into(), format!("http://{address}"))),
        _ => {}
    }
    match r.below(10) {
        0 => {}
        1 => headers.push(("cookie".into(), "modbots_session=forged".into())),
        _ => headers.push(("cookie".into(), session.0.clone())),
    }
    match r.below(10) {
        0 => {}
        1 => headers.push(("x-csrf-token".into(), "0".repeat(64))),
        _ => headers.push(("x-csrf-token".into(), session.1.clone())),
    }
    let body = (method == "POST" || r.chance(0.1)).then(|| {
        if path == "/login" {
            format!(
                "token={}",
                hostile_text(r).chars().take(100).collect::<String>()
            )
        } else {
            hostile_json(r)
        }
    });
    if body.is_some() {
        headers.push((
            "content-type".into(),
            [
                "application/json",
                "application/json",
                "application/json",
                "text/plain",
                "application/x-www-form-urlencoded",
            ][r.below(5)]
            .into(),
        ));
    }
    (method, path, headers, body)
}

/// What the service has stored, as the list shows it: (id, name, request id, controller,
/// seed, population, generations, state).
fn stored(address: &str, session: &(String, String)) -> Vec<serde_json::Value> {
    let r = send(
        address,
        &Request::get("/api/experiments").header("cookie", &session.0),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    r.json().as_array().unwrap().clone()
}

fn history(address: &str, session: &(String, String), id: &str) -> serde_json::Value {
    send(
        address,
        &Request::get(&format!("/api/experiments/{id}")).header("cookie", &session.0),
    )
    .json()["history"]
        .clone()
}

fn alive(address: &str, session: &(String, String), after: &str) {
    let r: Response = send(
        address,
        &Request::get("/api/workers").header("cookie", &session.0),
    );
    assert_eq!(
        r.status, 200,
        "the dashboard no longer answers after {after}"
    );
}

#[test]
fn random_requests_crash_nothing_and_change_nothing_they_are_refused() {
    let data = scratch_dir("http-fuzz").join("data");
    let service = ServiceProcess::start(
        &data,
        &["--local-workers", "1", "--http", "127.0.0.1:0"],
        None,
    );
    let address = service.dashboard();
    let mut s = session(&address);
    // One finished experiment to read and replay; one queued behind it cannot be: it is
    // cancelled only if a random cancel is answered 200.
    let body = serde_json::json!({"request_id": "base", "name": "base", "config_toml": "controller = \"sine\"\nseed = 1\npopulation = 4\ngenerations = 2\n"});
    let r = send(
        &address,
        &Request::post("/api/experiments", "application/json", &body.to_string())
            .header("cookie", &s.0)
            .header("x-csrf-token", &s.1),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    let base = r.json()["id"].as_str().unwrap().to_string();
    let deadline = Instant::now() + Duration::from_secs(300);
    while stored(&address, &s)[0]["state"] != "finished" {
        assert!(
            Instant::now() < deadline,
            "the base experiment did not finish"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let before = stored(&address, &s);
    let base_history = history(&address, &s, &base);

    let mut known = vec![base.clone()];
    let mut created = Vec::new();
    let mut statuses = std::collections::BTreeMap::<u16, usize>::new();
    for k in 0..ITERATIONS {
        let mut r = rng(k);
        let (method, path, headers, body) = request(&mut r, &address, &known, &s);
        let what = format!("iteration {k}: {method} {path}");
        let mut req = Request {
            method: &method,
            path: &path,
            headers,
            body: body.map(String::into_bytes),
        };
        if method == "HEAD" {
            // A HEAD answer has no body to read to its end.
            req.method = "GET";
        }
        let answer = send(&address, &req);
        assert!((200..600).contains(&answer.status), "{what}: {answer:?}");
        *statuses.entry(answer.status).or_default() += 1;
        if answer.status == 201 {
            let id = answer.json()["id"].as_str().unwrap().to_string();
            created.push(id.clone());
            // Later requests read, replay and cancel it too.
            known.push(id);
        }
        if answer.status >= 500 && answer.status != 501 {
            panic!("{what}: a server error: {}", answer.text());
        }
        if path == "/logout" && answer.status == 303 {
            // A random logout ended the session: open another, as the browser would.
            s = session(&address);
        }
        if k % 25 == 24 {
            alive(&address, &s, &what);
        }
    }
    alive(&address, &s, "the last request");

    let after = stored(&address, &s);
    let ids: Vec<&str> = after.iter().map(|e| e["id"].as_str().unwrap()).collect();
    let expected: Vec<&str> = before
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .chain(created.iter().map(String::as_str))
        .collect();
    assert_eq!(ids, expected, "only accepted submits add experiments");
    for (b, a) in before.iter().zip(&after) {
        for field in [
            "name",
            "request_id",
            "controller",
            "seed",
            "population",
            "generations",
            "state",
            "best_fitness",
            "evaluations",
        ] {
            assert_eq!(a[field], b[field], "{field} of {}", b["id"]);
        }
    }
    assert_eq!(
        history(&address, &s, &base),
        base_history,
        "stored generations are unchanged"
    );
    let log = service.kill();
    assert!(!log.contains("panicked"), "{log}");
    eprintln!(
        "statuses over {ITERATIONS} requests: {statuses:?}; experiments created: {}",
        created.len()
    );
}
