//! The dashboard (`modbots serve --http`) over real HTTP, against a real service process:
//! every page and endpoint, and every refusal (no session, no or a wrong token, no CSRF token,
//! bad TOML, unknown ids, a foreign Host or Origin). The browser tests are in
//! `dashboard_browser.rs`.

use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use modbots_tests::http::{EventStream, Request, Response, csrf_of, send};
use modbots_tests::{ServiceProcess, run, scratch_dir, stderr};
use std::time::{Duration, Instant};

fn spec(controller: &str, seed: u64, population: usize, generations: u64) -> String {
    format!(
        "controller = \"{controller}\"\nseed = {seed}\npopulation = {population}\ngenerations = {generations}\n"
    )
}

/// A browser's session: its cookie and CSRF token, got from a page.
struct Browser {
    address: String,
    cookie: String,
    csrf: String,
}

/// The session cookie a response sets, checked to be HttpOnly and SameSite=Strict.
fn cookie_of(r: &Response) -> String {
    let set = r
        .header("set-cookie")
        .unwrap_or_else(|| panic!("no cookie set: {r:?}"));
    assert!(set.contains("HttpOnly"), "{set}");
    assert!(set.contains("SameSite=Strict"), "{set}");
    set.split(';').next().unwrap().to_string()
}

impl Browser {
    fn get(&self, path: &str) -> Response {
        send(
            &self.address,
            &Request::get(path).header("cookie", &self.cookie),
        )
    }

    fn post_json(&self, path: &str, body: &serde_json::Value) -> Response {
        send(
            &self.address,
            &Request::post(path, "application/json", &body.to_string())
                .header("cookie", &self.cookie)
                .header("x-csrf-token", &self.csrf)
                .header("origin", &format!("http://{}", self.address)),
        )
    }

    fn submit(&self, request_id: &str, name: &str, toml: &str) -> Response {
        self.post_json(
            "/api/experiments",
            &serde_json::json!({"request_id": request_id, "name": name, "config_toml": toml}),
        )
    }

    /// Follows the experiment's event stream to its final status; returns the generations
    /// seen and that status.
    fn follow(&self, id: &str) -> (Vec<u64>, serde_json::Value) {
        let path = format!("/api/experiments/{id}/events");
        let mut events = EventStream::open(
            &self.address,
            &Request::get(&path).header("cookie", &self.cookie),
        );
        assert_eq!(events.status, 200);
        let deadline = Instant::now() + Duration::from_secs(600);
        let mut generations = Vec::new();
        loop {
            assert!(Instant::now() < deadline, "{id} did not end");
            let Some((name, data)) = events.next(Duration::from_secs(5)) else {
                continue;
            };
            let value: serde_json::Value = serde_json::from_str(&data).unwrap();
            match name.as_str() {
                "generation" => generations.push(value["generation"].as_u64().unwrap()),
                "status"
                    if matches!(
                        value["state"].as_str(),
                        Some("finished" | "cancelled" | "failed")
                    ) =>
                {
                    return (generations, value);
                }
                "status" => {}
                other => panic!("unexpected event {other}: {data}"),
            }
        }
    }
}

/// Opens a session on a service without a token: the first page gives the cookie.
fn browse(address: &str) -> Browser {
    let page = send(address, &Request::get("/"));
    assert_eq!(page.status, 200, "{}", page.text());
    Browser {
        address: address.to_string(),
        cookie: cookie_of(&page),
        csrf: csrf_of(&page.text()),
    }
}

const HOSTILE: &str = "<script>alert('pwned')</script> & \"quotes\"";

#[test]
fn the_dashboard_serves_every_page_and_endpoint_and_refuses_what_it_must() {
    let data = scratch_dir("dashboard-open").join("data");
    let service = ServiceProcess::start(
        &data,
        &["--local-workers", "1", "--http", "127.0.0.1:0"],
        None,
    );
    let address = service.dashboard();
    let grpc = service.address.clone();

    // No session: the API refuses, a page opens one (loopback without a token).
    let r = send(&address, &Request::get("/api/experiments"));
    assert_eq!(r.status, 401, "{}", r.text());
    let b = browse(&address);
    let page = b.get("/");
    let policy = page.header("content-security-policy").unwrap();
    assert!(
        policy.contains("default-src 'none'") && policy.contains("script-src 'self'"),
        "{policy}"
    );
    assert_eq!(page.header("x-content-type-options"), Some("nosniff"));
    assert_eq!(page.header("x-frame-options"), Some("DENY"));
    assert!(
        page.header("set-cookie").is_none(),
        "a known session gets no new cookie"
    );
    let forged = send(
        &address,
        &Request::get("/api/experiments").header("cookie", "modbots_session=00"),
    );
    assert_eq!(forged.status, 401);

    // Submits: with the hostile name; the same again; a different spec under the same id.
    let r = b.submit("r1", HOSTILE, &spec("sine", 1, 4, 3));
    assert_eq!(r.status, 201, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();
    assert_eq!(r.json()["created"], true);
    let again = b.submit("r1", HOSTILE, &spec("sine", 1, 4, 3));
    assert_eq!(
        (again.status, again.json()["id"].as_str()),
        (200, Some(id.as_str()))
    );
    assert_eq!(again.json()["created"], false);
    let conflict = b.submit("r1", HOSTILE, &spec("sine", 2, 4, 3));
    assert_eq!(conflict.status, 409, "{}", conflict.text());
    assert!(
        conflict.json()["error"]
            .as_str()
            .unwrap()
            .contains("different spec")
    );

    // State-changing requests need the CSRF token.
    let body =
        serde_json::json!({"request_id": "r2", "config_toml": spec("sine", 1, 4, 1)}).to_string();
    for csrf in [None, Some("0".repeat(64))] {
        let mut request = Request::post("/api/experiments", "application/json", &body)
            .header("cookie", &b.cookie);
        if let Some(c) = &csrf {
            request = request.header("x-csrf-token", c);
        }
        let r = send(&address, &request);
        assert_eq!(r.status, 403, "{csrf:?}: {}", r.text());
        assert!(r.text().contains("x-csrf-token"), "{}", r.text());
    }

    // Bad specs get the gRPC Submit's own messages.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut grpc_client = rt.block_on(async {
        ExperimentsClient::connect(format!("http://{grpc}"))
            .await
            .unwrap()
    });
    for (k, bad) in [
        "this is not toml".to_string(),
        "controller = \"dragon\"\n".into(),
        "controller = \"sine\"\npopulation = 1000000000\n".into(),
    ]
    .iter()
    .enumerate()
    {
        let r = b.submit(&format!("bad{k}"), "", bad);
        assert_eq!(r.status, 400, "{}", r.text());
        let ours = r.json()["error"].as_str().unwrap().to_string();
        let theirs = rt
            .block_on(grpc_client.submit(pb::SubmitRequest {
                request_id: format!("bad{k}"),
                name: String::new(),
                config_toml: bad.clone(),
                weight: 0,
            }))
            .unwrap_err();
        assert_eq!(theirs.code(), tonic::Code::InvalidArgument);
        assert_eq!(ours, theirs.message(), "the same message as gRPC");
    }
    for (body, says) in [
        ("{", "JSON"),
        ("{\"config_toml\": \"\"}", "request_id"),
        (
            "{\"request_id\": \"x\", \"config_toml\": \"\", \"bogus\": 1}",
            "bogus",
        ),
    ] {
        let r = send(
            &address,
            &Request::post("/api/experiments", "application/json", body)
                .header("cookie", &b.cookie)
                .header("x-csrf-token", &b.csrf),
        );
        assert_eq!(r.status, 400, "{body}: {}", r.text());
        assert!(r.text().contains(says), "{body}: {}", r.text());
    }
    let r = b.submit("badid with spaces", "", &spec("sine", 1, 4, 1));
    assert_eq!(r.status, 400);
    assert!(r.json()["error"].as_str().unwrap().contains("request_id"));

    // The experiment's events: every generation once, then the final status.
    let (generations, last) = b.follow(&id);
    assert_eq!(generations, vec![0, 1, 2, 3]);
    assert_eq!(last["state"], "finished");
    assert_eq!(last["name"], HOSTILE, "names travel as data, unchanged");
    // A stream from generation 2 sends only 2 and 3.
    let mut events = EventStream::open(
        &address,
        &Request::get(&format!("/api/experiments/{id}/events?from=2")).header("cookie", &b.cookie),
    );
    assert_eq!(
        events.header_value("content-type").as_deref(),
        Some("text/event-stream")
    );
    let firsts: Vec<_> = (0..3)
        .filter_map(|_| events.next(Duration::from_secs(10)))
        .collect();
    assert_eq!(
        firsts.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        ["generation", "generation", "status"]
    );
    let r = b.get(&format!("/api/experiments/{id}/events?from=two"));
    assert_eq!(r.status, 400);
    assert!(
        r.text().contains("from must be a whole number"),
        "{}",
        r.text()
    );

    // The list, the detail, and the list's stream.
    let list = b.get("/api/experiments");
    assert_eq!(list.status, 200);
    assert!(
        list.header("content-type")
            .unwrap()
            .starts_with("application/json")
    );
    let e = &list.json()[0];
    assert_eq!(
        (
            e["id"].as_str(),
            e["state"].as_str(),
            e["generation"].as_u64()
        ),
        (Some(id.as_str()), Some("finished"), Some(3))
    );
    assert_eq!(e["controller"], "sine");
    assert_eq!(e["evaluations"], 16);
    assert!(e["evaluations_per_second"].as_f64().unwrap() > 0.0);
    let detail = b.get(&format!("/api/experiments/{id}")).json();
    assert_eq!(detail["history"].as_array().unwrap().len(), 4);
    assert!(
        detail["config_toml"]
            .as_str()
            .unwrap()
            .contains("population = 4")
    );
    let best = detail["history"][3]["best_so_far"].as_f64().unwrap();
    assert_eq!(e["best_fitness"].as_f64(), Some(best));
    let mut all = EventStream::open(
        &address,
        &Request::get("/api/events").header("cookie", &b.cookie),
    );
    let (name, data) = all.next(Duration::from_secs(10)).expect("the list at once");
    assert_eq!(name, "experiments");
    assert!(data.contains(&id), "{data}");

    // The individual the viewer shows by default is the best so far, as over gRPC.
    let best_grpc = rt
        .block_on(grpc_client.results(pb::ResultsRequest {
            id: id.clone(),
            best_genome: true,
            ..Default::default()
        }))
        .unwrap()
        .into_inner()
        .individual
        .unwrap();
    let who = b.get(&format!("/api/experiments/{id}/individual")).json();
    assert_eq!(who["fitness"].as_f64(), best_grpc.fitness);
    assert_eq!(who["generation"].as_u64(), Some(best_grpc.generation));
    assert_eq!(who["index"].as_u64(), Some(u64::from(best_grpc.index)));
    let named = format!(
        "generation={}&individual={}",
        who["generation"], who["index"]
    );
    let glb = b.get(&format!(
        "/api/experiments/{id}/individual/episode.glb?{named}"
    ));
    assert_eq!(glb.status, 200, "{}", glb.text());
    assert_eq!(glb.header("content-type"), Some("model/gltf-binary"));
    assert_eq!(
        glb.header("x-modbots-reproduced"),
        Some("true"),
        "the replay is bit for bit"
    );
    let gltf = gltf::Gltf::from_slice(&glb.body).expect("a valid glTF binary");
    assert_eq!(gltf.animations().count(), 1);
    let again = b.get(&format!(
        "/api/experiments/{id}/individual/episode.glb?{named}"
    ));
    assert_eq!(again.body, glb.body, "kept replays are the same bytes");
    let svg = b.get(&format!(
        "/api/experiments/{id}/individual/body.svg?generation=0&individual=1"
    ));
    assert_eq!(svg.header("content-type"), Some("image/svg+xml"));
    assert!(svg.text().starts_with("<svg"), "{}", svg.text());
    for (path, status, says) in [
        (
            format!("/api/experiments/{id}/individual?generation=x"),
            400,
            "generation must be a whole number",
        ),
        (
            format!("/api/experiments/{id}/individual?generation=9"),
            404,
            "generation 9 is not committed",
        ),
        (
            format!("/api/experiments/{id}/individual?generation=1&individual=99"),
            404,
            "no individual 99",
        ),
        (
            "/api/experiments/nope/individual".to_string(),
            404,
            "no experiment \"nope\"",
        ),
        (
            "/api/experiments/nope".to_string(),
            404,
            "no experiment \"nope\"",
        ),
        (
            "/api/experiments/nope/events".to_string(),
            404,
            "no experiment",
        ),
        ("/api/nothing".to_string(), 404, "no endpoint /api/nothing"),
    ] {
        let r = b.get(&path);
        assert_eq!(r.status, status, "{path}: {}", r.text());
        assert!(
            r.json()["error"].as_str().unwrap().contains(says),
            "{path}: {}",
            r.text()
        );
    }

    // Cancel: a long experiment is cancelled; cancelling it again, or an unknown one, is refused.
    let long = b.submit("long", "long", &spec("copy", 3, 4, 100000));
    let long_id = long.json()["id"].as_str().unwrap().to_string();
    let r = b.post_json(
        &format!("/api/experiments/{long_id}/cancel"),
        &serde_json::json!({}),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let (_, last) = b.follow(&long_id);
    assert_eq!(last["state"], "cancelled");
    let r = b.post_json(
        &format!("/api/experiments/{id}/cancel"),
        &serde_json::json!({}),
    );
    assert_eq!(r.status, 409, "{}", r.text());
    assert!(
        r.json()["error"]
            .as_str()
            .unwrap()
            .contains("already ended"),
        "{}",
        r.text()
    );
    let r = b.post_json("/api/experiments/nope/cancel", &serde_json::json!({}));
    assert_eq!(r.status, 404);

    // Workers: the one local worker, dialled, with the jobs it did.
    let workers = b.get("/api/workers").json();
    let w = &workers[0];
    assert_eq!(workers.as_array().unwrap().len(), 1, "{workers}");
    assert_eq!(w["threads"], 1);
    assert!(w["jobs_done"].as_u64().unwrap() >= 13, "{w}");
    assert!(w["pace"].as_f64().is_some_and(|p| p > 0.0), "{w}");
    assert!(w["slow"].is_boolean(), "{w}");
    assert_eq!(w["last_heartbeat_seconds_ago"], serde_json::Value::Null);

    // Pages: each a fixed skeleton that carries no user text at all, so nothing to escape.
    for path in [
        "/".to_string(),
        format!("/experiments/{id}"),
        "/workers".into(),
        "/submit".into(),
        format!("/viewer/{id}"),
    ] {
        let r = b.get(&path);
        assert_eq!(r.status, 200, "{path}");
        assert!(r.header("content-type").unwrap().starts_with("text/html"));
        let html = r.text();
        assert!(
            !html.contains("pwned"),
            "{path} carries a user's text: {html}"
        );
        assert_eq!(
            html.matches("<script").count(),
            if path.starts_with("/viewer") { 2 } else { 1 },
            "{path}: {html}"
        );
    }
    for path in ["/experiments/nope", "/viewer/nope", "/nowhere"] {
        let r = b.get(path);
        assert_eq!(r.status, 404, "{path}");
        assert!(r.header("content-type").unwrap().starts_with("text/html"));
    }
    let hostile_path = b.get("/experiments/%3Cb%3Ebold%3C%2Fb%3E");
    assert_eq!(hostile_path.status, 404);
    assert!(
        !hostile_path.text().contains("<b>bold"),
        "{}",
        hostile_path.text()
    );
    assert!(
        hostile_path.text().contains("&lt;b&gt;bold"),
        "{}",
        hostile_path.text()
    );

    // Assets: compiled in, three.js with its licence.
    for (path, kind) in [
        ("/assets/app.js", "text/javascript"),
        ("/assets/app.css", "text/css"),
        (
            "/assets/vendor/three/build/three.module.js",
            "text/javascript",
        ),
        (
            "/assets/vendor/three/examples/jsm/loaders/GLTFLoader.js",
            "text/javascript",
        ),
        ("/assets/vendor/three/LICENSE", "text/plain"),
    ] {
        let r = send(&address, &Request::get(path));
        assert_eq!(r.status, 200, "{path}");
        assert!(
            r.header("content-type").unwrap().starts_with(kind),
            "{path}"
        );
    }
    assert_eq!(send(&address, &Request::get("/assets/nope.js")).status, 404);

    // Host and Origin: only this server's, on every path, on loopback too.
    for (name, value) in [
        ("host", "evil.example:80".to_string()),
        (
            "host",
            format!(
                "localhost.evil.example:{}",
                address.rsplit(':').next().unwrap()
            ),
        ),
        ("origin", "http://evil.example".to_string()),
        ("origin", "null".to_string()),
        ("origin", format!("https://{address}")),
    ] {
        for path in ["/", "/api/experiments", "/assets/app.js", "/login"] {
            let r = send(
                &address,
                &Request::get(path)
                    .header("cookie", &b.cookie)
                    .header(name, &value),
            );
            assert_eq!(r.status, 403, "{name}: {value} on {path}: {}", r.text());
            assert!(r.text().contains("refused"), "{}", r.text());
        }
        let r = send(
            &address,
            &Request::post("/api/experiments", "application/json", &body)
                .header("cookie", &b.cookie)
                .header("x-csrf-token", &b.csrf)
                .header(name, &value),
        );
        assert_eq!(r.status, 403, "{name}: {value} on a submit");
    }
    let port = address.rsplit(':').next().unwrap();
    let r = send(
        &address,
        &Request::get("/api/experiments")
            .header("cookie", &b.cookie)
            .header("host", &format!("localhost:{port}")),
    );
    assert_eq!(r.status, 200);

    // Nothing refused changed anything: two experiments, as submitted.
    let ids: Vec<String> = b
        .get("/api/experiments")
        .json()
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(ids, [id, long_id]);
    let log = service.kill();
    assert!(!log.contains("panicked"), "{log}");
}

#[test]
fn with_a_token_a_browser_logs_in_once_for_a_session_cookie() {
    let token = "dashboard-token-0123456789";
    let data = scratch_dir("dashboard-token").join("data");
    let service = ServiceProcess::start(
        &data,
        &[
            "--local-workers",
            "0",
            "--http",
            "127.0.0.1:0",
            "--http-host",
            "node1.example",
        ],
        Some(token),
    );
    let address = service.dashboard();
    let port = address.rsplit(':').next().unwrap().to_string();

    // Without a session: pages go to the login, the API refuses.
    let r = send(&address, &Request::get("/"));
    assert_eq!((r.status, r.header("location")), (303, Some("/login")));
    assert!(
        r.header("set-cookie").is_none(),
        "no session without the token"
    );
    assert_eq!(
        send(&address, &Request::get("/api/experiments")).status,
        401
    );
    assert_eq!(send(&address, &Request::get("/api/workers")).status, 401);
    let login = send(&address, &Request::get("/login"));
    assert_eq!(login.status, 200);
    assert!(login.text().contains("name=\"token\""));

    // A wrong token, or none, is refused; the right one opens a session.
    for wrong in ["token=dashboard-token-0123456788", "token=", "nothing"] {
        let r = send(
            &address,
            &Request::post("/login", "application/x-www-form-urlencoded", wrong),
        );
        assert_eq!(r.status, 401, "{wrong}");
        assert!(r.header("set-cookie").is_none());
        assert!(
            r.text().contains("not the service&#39;s token"),
            "{}",
            r.text()
        );
    }
    let r = send(
        &address,
        &Request::post(
            "/login",
            "application/x-www-form-urlencoded",
            &format!("token={token}"),
        )
        .header("origin", &format!("http://{address}")),
    );
    assert_eq!((r.status, r.header("location")), (303, Some("/")));
    let cookie = cookie_of(&r);
    let page = send(&address, &Request::get("/").header("cookie", &cookie));
    assert_eq!(page.status, 200);
    assert!(page.text().contains("id=\"logout\""));
    let b = Browser {
        address: address.clone(),
        cookie: cookie.clone(),
        csrf: csrf_of(&page.text()),
    };
    let r = b.submit("t1", "tokened", &spec("sine", 1, 4, 1));
    assert_eq!(r.status, 201, "{}", r.text());

    // The node's name given with --http-host is accepted; others are not.
    let r = send(
        &address,
        &Request::get("/api/experiments")
            .header("cookie", &cookie)
            .header("host", &format!("node1.example:{port}")),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let r = send(
        &address,
        &Request::get("/api/experiments")
            .header("cookie", &cookie)
            .header("host", &format!("node2.example:{port}")),
    );
    assert_eq!(r.status, 403);

    // Logout needs the CSRF token, and ends the session.
    let r = send(
        &address,
        &Request::post("/logout", "text/plain", "").header("cookie", &cookie),
    );
    assert_eq!(r.status, 403);
    let r = send(
        &address,
        &Request::post("/logout", "text/plain", "")
            .header("cookie", &cookie)
            .header("x-csrf-token", &b.csrf),
    );
    assert_eq!(r.status, 303);
    assert!(r.header("set-cookie").unwrap().contains("Max-Age=0"));
    assert_eq!(
        send(
            &address,
            &Request::get("/api/experiments").header("cookie", &cookie)
        )
        .status,
        401
    );
    let log = service.kill();
    assert!(
        log.contains("a login with a wrong token was refused"),
        "{log}"
    );
}

#[test]
fn serve_refuses_a_dashboard_others_could_reach_without_a_token() {
    let data = scratch_dir("dashboard-exposed").join("data");
    let data = data.to_str().unwrap();
    for (args, says) in [
        (&["--http", "0.0.0.0:0"][..], "token is required"),
        (
            &["--http", "127.0.0.1:0", "--http-host", "bad/name"][..],
            "--http-host \"bad/name\"",
        ),
        (&["--http-host", "node1"][..], "--http"),
    ] {
        let mut all = vec!["serve", "--data", data, "--local-workers", "0"];
        all.extend_from_slice(args);
        let o = run("modbots", &all, None);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
}
