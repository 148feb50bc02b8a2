//! The dashboard: `modbots serve --http ADDR` serves the experiment service to a browser.
//!
//! Pages for the experiments, one experiment (live curves over server-sent events, its
//! configuration, cancel), the workers, a submit form, and a 3-D viewer of any stored
//! individual, whose episode is replayed in this process. Everything the browser loads is
//! compiled into the binary (three.js vendored under `assets/vendor/three`).
//!
//! Layers: `guard` (Host and Origin checks, sessions, CSRF: every request passes it first),
//! `pages` (the HTML and the assets), `api` (JSON and event streams over [`Service`]),
//! `viewer` (stored individuals, their diagrams and replays). Data flows one way: the service's
//! state → JSON → the page's scripts, which put every text into the page as text.

mod api;
mod guard;
pub(crate) use guard::Hosts;
mod pages;
mod viewer;

use super::Service;
use super::workers::Membership;
use crate::stop::Stop;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::{HeaderValue, header};
use axum::middleware;
use axum::routing::{get, post};
use modbots_proto::auth::Token;
use std::sync::Arc;

/// Where and to whom the dashboard is served.
pub struct HttpOptions {
    /// Its listener.
    pub listener: tokio::net::TcpListener,
    /// Host names it may be addressed by besides IP literals and `localhost` (e.g. the cluster
    /// node's name); any other `Host` is refused.
    pub hosts: Vec<String>,
}

/// What the handlers share.
pub(crate) struct Dashboard {
    service: Arc<Service>,
    membership: Arc<Membership>,
    replays: viewer::Replays,
    /// Requested when the service stops: open event streams end.
    stop: Stop,
    login: bool,
}

impl Dashboard {
    fn needs_login(&self) -> bool {
        self.login
    }
}

/// Adds the headers every response carries: the Content-Security-Policy, no sniffing, no
/// framing, no referrer, and no caching of anything but the assets.
async fn harden(
    request: axum::extract::Request,
    next: middleware::Next,
) -> axum::response::Response {
    let asset = request.uri().path().starts_with("/assets/");
    let mut response = next.run(request).await;
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_SECURITY_POLICY, pages::POLICY.clone());
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    headers.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    if !asset {
        headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    }
    response
}

/// The dashboard's routes over `service`, guarded for `hosts` and `token`.
pub(crate) fn router(
    service: Arc<Service>,
    membership: Arc<Membership>,
    hosts: guard::Hosts,
    token: Option<Token>,
    stop: Stop,
) -> Router {
    let guard = Arc::new(guard::Guard {
        hosts,
        sessions: guard::Sessions::new(token),
    });
    let dashboard = Arc::new(Dashboard {
        service,
        membership,
        replays: viewer::Replays::default(),
        stop,
        login: guard.sessions.needs_login(),
    });
    let login = Router::new()
        .route("/login", get(pages::login_form).post(pages::login))
        .route("/logout", post(guard::logout))
        .with_state(guard.clone());
    Router::new()
        .route("/", get(pages::experiments))
        .route("/experiments/{id}", get(pages::experiment))
        .route("/workers", get(pages::workers))
        .route("/submit", get(pages::submit))
        .route("/viewer/{id}", get(pages::viewer))
        .route("/assets/{*path}", get(pages::asset))
        .route(
            "/favicon.ico",
            get(|| async { axum::response::Redirect::permanent("/assets/favicon.svg") }),
        )
        .route("/api/experiments", get(api::list).post(api::submit))
        .route("/api/experiments/{id}", get(api::get))
        .route("/api/experiments/{id}/cancel", post(api::cancel))
        .route("/api/experiments/{id}/events", get(api::events))
        .route("/api/experiments/{id}/individual", get(viewer::individual))
        .route(
            "/api/experiments/{id}/individual/body.svg",
            get(viewer::body_svg),
        )
        .route(
            "/api/experiments/{id}/individual/episode.glb",
            get(viewer::episode_glb),
        )
        .route("/api/events", get(api::list_events))
        .route("/api/workers", get(api::workers))
        .fallback(pages::fallback)
        .with_state(dashboard)
        .merge(login)
        .layer(DefaultBodyLimit::max(4 * super::MAX_SPEC_BYTES))
        .layer(middleware::from_fn_with_state(guard, guard::check))
        .layer(middleware::from_fn(harden))
}

/// Serves the dashboard on `listener` until `stop`; open event streams end then, and the
/// server waits at most five seconds for requests in progress.
pub(crate) async fn serve(
    listener: tokio::net::TcpListener,
    router: Router,
    stop: Stop,
) -> anyhow::Result<()> {
    let local = listener.local_addr()?;
    tracing::info!("serving the dashboard on http://{local}/");
    let graceful = stop.clone();
    let server = axum::serve(listener, router).with_graceful_shutdown(async move {
        graceful.stopped().await;
    });
    let mut server = std::pin::pin!(server.into_future());
    tokio::select! {
        served = &mut server => return Ok(served?),
        () = stop.stopped() => {}
    }
    match tokio::time::timeout(std::time::Duration::from_secs(5), server).await {
        Ok(served) => Ok(served?),
        Err(_) => Ok(()),
    }
}
