//! The dashboard's pages and static assets, all compiled into the binary. A page is a fixed
//! skeleton: every text from users or workers (names, errors, TOML, addresses) reaches the
//! browser only as JSON and is put into the page as text by its script (`textContent`, never
//! markup), and the Content-Security-Policy runs no script but the binary's own files.

use super::Dashboard;
use super::guard::{Guard, Session, set_cookie};
use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{Html, IntoResponse, Redirect, Response};
use axum::{Extension, Form};
use base64::Engine;
use serde::Deserialize;
use sha2::Digest;
use std::sync::{Arc, LazyLock};

/// The import map the viewer's modules resolve `three` by (an inline script, allowed by its
/// hash).
const IMPORT_MAP: &str = r#"{"imports":{"three":"/assets/vendor/three/build/three.module.js","three/addons/":"/assets/vendor/three/examples/jsm/"}}"#;

/// The Content-Security-Policy of every response.
pub(crate) static POLICY: LazyLock<HeaderValue> = LazyLock::new(|| {
    let hash = base64::engine::general_purpose::STANDARD.encode(sha2::Sha256::digest(IMPORT_MAP));
    HeaderValue::from_str(&format!(
        "default-src 'none'; script-src 'self' 'sha256-{hash}'; style-src 'self'; \
         img-src 'self' data: blob:; connect-src 'self' blob:; form-action 'self'; \
         frame-ancestors 'none'; base-uri 'none'"
    ))
    .expect("a valid header")
});

/// Escapes text for HTML element content and quoted attributes.
pub(crate) fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A page: its title, its script (`/assets/NAME.js`) and its skeleton.
struct Page<'a> {
    title: &'a str,
    script: &'a str,
    body: &'a str,
    /// Whether it loads three.js (the import map).
    three: bool,
}

fn render(page: Page<'_>, session: Option<&Session>, login: bool) -> Html<String> {
    let Page {
        title,
        script,
        body,
        three,
    } = page;
    let csrf = session.map(|s| s.csrf.as_str()).unwrap_or("");
    let import_map = if three {
        format!("<script type=\"importmap\">{IMPORT_MAP}</script>\n")
    } else {
        String::new()
    };
    let logout = if login {
        r#"<button type="button" id="logout">Log out</button>"#
    } else {
        ""
    };
    Html(format!(
        r#"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="csrf-token" content="{csrf}">
<title>{title} · modbots</title>
<link rel="stylesheet" href="/assets/app.css">
<link rel="icon" href="/assets/favicon.svg">
{import_map}<script type="module" src="/assets/{script}.js"></script>
</head>
<body>
<header>
<span class="brand">modbots</span>
<nav><a href="/">Experiments</a><a href="/workers">Workers</a><a href="/submit">Submit</a></nav>
{logout}
</header>
<main>
{body}
</main>
</body>
</html>
"#,
        csrf = escape(csrf),
        title = escape(title),
        script = escape(script),
    ))
}

const EXPERIMENTS: &str = r##"<h1>Experiments</h1>
<div class="controls">
<label>State <select id="state-filter">
<option value="">all</option><option>queued</option><option>running</option>
<option>finished</option><option>cancelled</option><option>failed</option>
</select></label>
<span id="count"></span>
<span id="live" class="live">connecting…</span>
</div>
<table id="experiments">
<thead><tr>
<th data-key="id">id</th><th data-key="name">name</th><th data-key="controller">controller</th>
<th data-key="state">state</th><th data-key="generation">generation</th>
<th data-key="best_fitness">best fitness</th><th data-key="evaluations_per_second">evaluations/s</th>
<th data-key="failures">failures</th>
</tr></thead>
<tbody></tbody>
</table>"##;

const EXPERIMENT: &str = r##"<h1>Experiment <span id="title"></span></h1>
<p id="error" class="error" hidden></p>
<dl id="summary" class="summary"></dl>
<p class="actions"><a id="viewer-link" href="#">View the best robot in 3-D</a>
<button type="button" id="cancel" hidden>Cancel…</button>
<span id="live" class="live">connecting…</span></p>
<div class="charts">
<figure><figcaption>Fitness per generation</figcaption><svg id="fitness-chart" class="chart"></svg></figure>
<figure><figcaption>Modules per generation (means)</figcaption><svg id="modules-chart" class="chart"></svg></figure>
</div>
<h2>Configuration</h2>
<pre id="config"></pre>"##;

const WORKERS: &str = r##"<h1>Workers</h1>
<p class="note">Workers that joined (<code>modbots-worker serve --master</code>) heartbeat every
second; those the service was started with are dialled and do not.</p>
<table id="workers">
<thead><tr><th>address</th><th>threads</th><th>jobs done</th><th>failed evaluations</th>
<th>lost sessions</th><th>pace</th><th>joined</th><th>last heartbeat</th></tr></thead>
<tbody></tbody>
</table>
<p id="none" hidden>No worker is in the pool.</p>"##;

const SUBMIT: &str = r##"<h1>Submit an experiment</h1>
<form id="submit-form">
<label>Name <input name="name" id="name" maxlength="200"></label>
<label>Request id <input name="request_id" id="request_id" required maxlength="128">
<small>Submitting the same request id again returns the same experiment.</small></label>
<label>Weight <input name="weight" id="weight" type="number" min="1" max="64" value="1"></label>
<label>Experiment TOML <textarea name="config_toml" id="config_toml" rows="16" spellcheck="false">controller = "sine"
seed = 1
</textarea></label>
<button type="submit">Submit</button>
</form>
<p id="submit-error" class="error" hidden></p>"##;

const VIEWER: &str = r##"<h1>Experiment <a id="experiment-link"></a>: <span id="who"></span></h1>
<p id="error" class="error" hidden></p>
<div class="viewer">
<div class="stage"><canvas id="scene"></canvas>
<div class="playback">
<button type="button" id="play">Pause</button>
<input type="range" id="time" min="0" max="22" step="0.02" value="0">
<span id="clock">0.00 s</span>
</div>
<p id="status" class="note">Replaying the episode…</p>
<p><a id="download" download>Download the episode (.glb)</a></p>
</div>
<figure class="tree"><figcaption>Body tree (pruned modules marked)</figcaption>
<img id="tree" alt="body tree diagram"></figure>
</div>
<dl id="facts" class="summary"></dl>"##;

const LOGIN: &str = r##"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>Log in · modbots</title>
<link rel="stylesheet" href="/assets/app.css">
<link rel="icon" href="/assets/favicon.svg">
</head>
<body>
<main class="login">
<h1>modbots</h1>
<form method="post" action="/login">
<label>Token <input type="password" name="token" autocomplete="current-password" required autofocus></label>
<button type="submit">Log in</button>
</form>
<p class="error">{message}</p>
<p class="note">The token is the service's (<code>--token-file</code> or <code>MODBOTS_TOKEN</code>).
It is exchanged once for a session cookie.</p>
</main>
</body>
</html>
"##;

/// A page of one experiment, or Not found if there is no such experiment.
fn of_experiment(d: &Dashboard, s: &Session, id: &str, page: Page<'_>) -> Response {
    match d.service.experiment(id) {
        Ok(_) => render(page, Some(s), d.needs_login()).into_response(),
        Err(e) => not_found(&e.to_string()),
    }
}

/// `GET /`: the experiments.
pub(crate) async fn experiments(
    State(d): State<Arc<Dashboard>>,
    Extension(s): Extension<Session>,
) -> Html<String> {
    let page = Page {
        title: "Experiments",
        script: "experiments",
        body: EXPERIMENTS,
        three: false,
    };
    render(page, Some(&s), d.needs_login())
}

/// `GET /experiments/{id}`: one experiment.
pub(crate) async fn experiment(
    State(d): State<Arc<Dashboard>>,
    Extension(s): Extension<Session>,
    Path(id): Path<String>,
) -> Response {
    let page = Page {
        title: "Experiment",
        script: "experiment",
        body: EXPERIMENT,
        three: false,
    };
    of_experiment(&d, &s, &id, page)
}

/// `GET /viewer/{id}?generation=G&individual=I`: the 3-D viewer (default: the best so far).
pub(crate) async fn viewer(
    State(d): State<Arc<Dashboard>>,
    Extension(s): Extension<Session>,
    Path(id): Path<String>,
) -> Response {
    let page = Page {
        title: "Viewer",
        script: "viewer",
        body: VIEWER,
        three: true,
    };
    of_experiment(&d, &s, &id, page)
}

/// `GET /workers`.
pub(crate) async fn workers(
    State(d): State<Arc<Dashboard>>,
    Extension(s): Extension<Session>,
) -> Html<String> {
    let page = Page {
        title: "Workers",
        script: "workers",
        body: WORKERS,
        three: false,
    };
    render(page, Some(&s), d.needs_login())
}

/// `GET /submit`: the submit form.
pub(crate) async fn submit(
    State(d): State<Arc<Dashboard>>,
    Extension(s): Extension<Session>,
) -> Html<String> {
    let page = Page {
        title: "Submit",
        script: "submit",
        body: SUBMIT,
        three: false,
    };
    render(page, Some(&s), d.needs_login())
}

/// A page that is not there.
pub(crate) fn not_found(why: &str) -> Response {
    let body = format!(
        "<h1>Not found</h1>\n<p class=\"error\">{}</p>\n<p><a href=\"/\">All experiments</a></p>",
        escape(why)
    );
    let page = Page {
        title: "Not found",
        script: "app",
        body: &body,
        three: false,
    };
    (StatusCode::NOT_FOUND, render(page, None, false)).into_response()
}

/// The fallback of every unknown path.
pub(crate) async fn fallback(uri: axum::http::Uri) -> Response {
    if uri.path().starts_with("/api/") {
        return super::api::ApiError(StatusCode::NOT_FOUND, format!("no endpoint {}", uri.path()))
            .into_response();
    }
    not_found(&format!("there is no page {}", uri.path()))
}

fn login_page(status: StatusCode, message: &str) -> Response {
    (status, Html(LOGIN.replace("{message}", &escape(message)))).into_response()
}

/// `GET /login`.
pub(crate) async fn login_form(State(guard): State<Arc<Guard>>) -> Response {
    if !guard.sessions.needs_login() {
        return Redirect::to("/").into_response();
    }
    login_page(StatusCode::OK, "")
}

#[derive(Debug, Deserialize)]
pub(crate) struct LoginForm {
    token: String,
}

/// `POST /login`: the token for a session cookie.
pub(crate) async fn login(
    State(guard): State<Arc<Guard>>,
    form: Result<Form<LoginForm>, axum::extract::rejection::FormRejection>,
) -> Response {
    if !guard.sessions.needs_login() {
        return Redirect::to("/").into_response();
    }
    let presented = form.map(|Form(f)| f.token).unwrap_or_default();
    match guard.sessions.login(&presented) {
        Some((id, _)) => {
            let mut response = Redirect::to("/").into_response();
            response
                .headers_mut()
                .insert(header::SET_COOKIE, set_cookie(&id));
            response
        }
        None => {
            // Slows a guesser down; the token's length does the rest.
            tokio::time::sleep(std::time::Duration::from_millis(250)).await;
            tracing::warn!("dashboard: a login with a wrong token was refused");
            login_page(StatusCode::UNAUTHORIZED, "That is not the service's token.")
        }
    }
}

/// A compiled-in file: its path under `/assets/`, its type and its bytes.
struct Asset {
    path: &'static str,
    kind: &'static str,
    bytes: &'static [u8],
}

macro_rules! assets {
    ($($path:literal => $kind:expr),* $(,)?) => {
        &[$(Asset {
            path: $path,
            kind: $kind,
            bytes: include_bytes!(concat!("assets/", $path)),
        }),*]
    };
}

const JS: &str = "text/javascript; charset=utf-8";

static ASSETS: &[Asset] = assets! {
    "app.css" => "text/css; charset=utf-8",
    "favicon.svg" => "image/svg+xml",
    "app.js" => JS,
    "chart.js" => JS,
    "experiments.js" => JS,
    "experiment.js" => JS,
    "workers.js" => JS,
    "submit.js" => JS,
    "viewer.js" => JS,
    "vendor/three/build/three.core.js" => JS,
    "vendor/three/build/three.module.js" => JS,
    "vendor/three/examples/jsm/loaders/GLTFLoader.js" => JS,
    "vendor/three/examples/jsm/controls/OrbitControls.js" => JS,
    "vendor/three/examples/jsm/utils/BufferGeometryUtils.js" => JS,
    "vendor/three/examples/jsm/utils/SkeletonUtils.js" => JS,
    "vendor/three/LICENSE" => "text/plain; charset=utf-8",
};

/// `GET /assets/{*path}`.
pub(crate) async fn asset(Path(path): Path<String>) -> Response {
    match ASSETS.iter().find(|a| a.path == path) {
        Some(a) => (
            [
                (header::CONTENT_TYPE, a.kind),
                (header::CACHE_CONTROL, "public, max-age=300"),
            ],
            a.bytes,
        )
            .into_response(),
        None => not_found(&format!("there is no asset {path}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escape_leaves_no_markup() {
        assert_eq!(
            escape(r#"<script>alert("x")</script> & 'y'"#),
            "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; &#39;y&#39;"
        );
    }

    #[test]
    fn pages_carry_no_inline_script_but_the_import_map() {
        for (body, three) in [(EXPERIMENTS, false), (VIEWER, true)] {
            let page = Page {
                title: "t",
                script: "s",
                body,
                three,
            };
            let html = render(page, None, true).0;
            let inline = html.matches("<script>").count()
                + html.matches("<script type=\"importmap\">").count();
            assert_eq!(inline, usize::from(three), "{html}");
        }
    }
}
