//! Who may use the dashboard, and from where.
//!
//! - **Host and Origin.** Every request's `Host` must name this server: an IP literal, or
//!   `localhost`, or a name given with `--http-host`. A page on
//!   another site that re-points its own name at 127.0.0.1 (DNS rebinding) therefore gets
//!   nothing, even on loopback. An `Origin`, when a browser sends one, must be this same
//!   host: cross-site scripts can neither read nor change anything.
//! - **Sessions.** With a token (required off loopback, as for gRPC), a browser exchanges it
//!   once, at `/login`, for a session cookie (`HttpOnly`, `SameSite=Strict`): scripts cannot
//!   read the cookie and other sites' requests do not carry it. Without a token (loopback only)
//!   a first page visit opens a session by itself.
//! - **CSRF.** Every state-changing request (POST) needs, besides the cookie, the session's
//!   CSRF token in the `x-csrf-token` header; pages carry it in a `<meta>` element.

use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Redirect, Response};
use modbots_proto::auth::Token;
use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The session cookie's name.
pub(crate) const COOKIE: &str = "modbots_session";
/// The header a state-changing request carries its CSRF token in.
pub(crate) const CSRF_HEADER: &str = "x-csrf-token";
/// Sessions older than this are forgotten (the browser logs in again).
const SESSION_LIFE: Duration = Duration::from_secs(12 * 3600);
/// At most this many sessions are kept; the oldest goes first.
const MAX_SESSIONS: usize = 1024;

/// The host names a request may address this server by. The port is not checked: a DNS
/// rebinding page reaches this server under its own name, which is what is refused, and an SSH
/// tunnel may forward any local port.
#[derive(Debug, Clone)]
pub(crate) struct Hosts {
    names: Vec<String>,
}

impl Hosts {
    /// This server, also reachable by `names` (e.g. a cluster node's DNS name).
    pub(crate) fn new(names: &[String]) -> Hosts {
        Hosts {
            names: names.iter().map(|n| n.to_ascii_lowercase()).collect(),
        }
    }

    /// Whether a `Host` header's value names this server.
    fn accepts(&self, host: &str) -> bool {
        let name = match host.rsplit_once(':') {
            // An IPv6 literal is bracketed; its colons are not a port.
            Some((name, port)) if !port.ends_with(']') => {
                if port.parse::<u16>().is_err() {
                    return false;
                }
                name
            }
            _ => host,
        };
        let name = name.to_ascii_lowercase();
        let literal = name
            .strip_prefix('[')
            .and_then(|n| n.strip_suffix(']'))
            .unwrap_or(&name);
        literal.parse::<IpAddr>().is_ok() || name == "localhost" || self.names.contains(&name)
    }
}

/// One browser's session.
#[derive(Debug, Clone)]
pub(crate) struct Session {
    /// What its state-changing requests must present.
    pub(crate) csrf: String,
    opened: Instant,
}

/// The open sessions, by cookie value.
pub(crate) struct Sessions {
    token: Option<Token>,
    open: Mutex<HashMap<String, Session>>,
}

/// 32 random bytes as hex, from the operating system's generator.
fn secret() -> String {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).expect("the operating system's random source");
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Compares in time independent of where the texts differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

impl Sessions {
    pub(crate) fn new(token: Option<Token>) -> Sessions {
        Sessions {
            token,
            open: Mutex::new(HashMap::new()),
        }
    }

    /// Whether a browser must log in with the token first.
    pub(crate) fn needs_login(&self) -> bool {
        self.token.is_some()
    }

    /// Opens a session; returns its cookie value.
    fn open(&self) -> (String, Session) {
        let id = secret();
        let session = Session {
            csrf: secret(),
            opened: Instant::now(),
        };
        let mut open = self.open.lock().expect("sessions lock");
        open.retain(|_, s| s.opened.elapsed() < SESSION_LIFE);
        if open.len() >= MAX_SESSIONS
            && let Some(oldest) = open
                .iter()
                .min_by_key(|(_, s)| s.opened)
                .map(|(k, _)| k.clone())
        {
            open.remove(&oldest);
        }
        open.insert(id.clone(), session.clone());
        (id, session)
    }

    /// The session a request's cookie names, if it is open.
    fn find(&self, headers: &HeaderMap) -> Option<(String, Session)> {
        let id = cookie(headers)?;
        let open = self.open.lock().expect("sessions lock");
        let session = open.get(id)?;
        (session.opened.elapsed() < SESSION_LIFE).then(|| (id.to_string(), session.clone()))
    }

    fn close(&self, id: &str) {
        self.open.lock().expect("sessions lock").remove(id);
    }

    /// Exchanges a token for a session, or None if it is not the token.
    pub(crate) fn login(&self, presented: &str) -> Option<(String, Session)> {
        let token = self.token.as_ref()?;
        same(token.expose().as_bytes(), presented.trim().as_bytes()).then(|| self.open())
    }
}

/// The session cookie's value in a request, if any.
fn cookie(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == COOKIE)
        .map(|(_, value)| value)
}

/// The `Set-Cookie` value that gives a browser session `id`.
pub(crate) fn set_cookie(id: &str) -> HeaderValue {
    HeaderValue::from_str(&format!(
        "{COOKIE}={id}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}",
        SESSION_LIFE.as_secs()
    ))
    .expect("hex is a valid header value")
}

/// The `Set-Cookie` value that ends a browser's session.
pub(crate) fn clear_cookie() -> HeaderValue {
    HeaderValue::from_static("modbots_session=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0")
}

/// A refusal as plain text (the guard answers before any page or API handler).
fn refuse(status: StatusCode, why: String) -> Response {
    (
        status,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        why,
    )
        .into_response()
}

/// What the guard needs: the names the server answers to and the sessions.
pub(crate) struct Guard {
    pub(crate) hosts: Hosts,
    pub(crate) sessions: Sessions,
}

/// Paths open without a session: the login page and the static assets (which hold no data).
fn public(path: &str) -> bool {
    path == "/login" || path == "/favicon.ico" || path.starts_with("/assets/")
}

/// The middleware every request goes through first (see the module's documentation).
pub(crate) async fn check(
    State(guard): State<Arc<Guard>>,
    mut request: Request,
    next: Next,
) -> Response {
    let headers = request.headers();
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    if !guard.hosts.accepts(host) {
        return refuse(
            StatusCode::FORBIDDEN,
            format!(
                "refused: Host {host:?} does not name this server (give its name with --http-host)"
            ),
        );
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        let expected = format!("http://{host}");
        if origin.as_bytes() != expected.as_bytes() {
            return refuse(
                StatusCode::FORBIDDEN,
                format!(
                    "refused: Origin {:?} is not this server ({expected})",
                    String::from_utf8_lossy(origin.as_bytes())
                ),
            );
        }
    }
    let path = request.uri().path().to_string();
    if public(&path) {
        return next.run(request).await;
    }
    let api = path.starts_with("/api/");
    let mut opened = None;
    let (id, session) = match guard.sessions.find(request.headers()) {
        Some(found) => found,
        None if api => {
            return refuse(
                StatusCode::UNAUTHORIZED,
                "refused: no session; log in at /login first".into(),
            );
        }
        None if guard.sessions.needs_login() => {
            return Redirect::to("/login").into_response();
        }
        None => {
            let (id, session) = guard.sessions.open();
            opened = Some(id.clone());
            (id, session)
        }
    };
    if request.method() != Method::GET && request.method() != Method::HEAD {
        let presented = request
            .headers()
            .get(CSRF_HEADER)
            .map(|v| v.as_bytes())
            .unwrap_or_default();
        if !same(presented, session.csrf.as_bytes()) {
            return refuse(
                StatusCode::FORBIDDEN,
                format!(
                    "refused: a {} needs the session's {CSRF_HEADER} header",
                    request.method()
                ),
            );
        }
    }
    request.extensions_mut().insert(SessionId(id));
    request.extensions_mut().insert(session);
    let mut response = next.run(request).await;
    if let Some(id) = opened {
        response
            .headers_mut()
            .append(header::SET_COOKIE, set_cookie(&id));
    }
    response
}

/// The cookie value of the request's session (for logout).
#[derive(Debug, Clone)]
pub(crate) struct SessionId(pub(crate) String);

/// `POST /logout`: ends the session.
pub(crate) async fn logout(
    State(guard): State<Arc<Guard>>,
    axum::Extension(SessionId(id)): axum::Extension<SessionId>,
) -> Response {
    guard.sessions.close(&id);
    let mut response = Redirect::to("/login").into_response();
    response
        .headers_mut()
        .insert(header::SET_COOKIE, clear_cookie());
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_accept_this_server_by_ip_localhost_or_given_name_only() {
        let hosts = Hosts::new(&["Node1.Fox".into()]);
        for ok in [
            "127.0.0.1:8080",
            "127.0.0.1",
            "localhost:9000",
            "LOCALHOST:8080",
            "[::1]:8080",
            "[::1]",
            "10.1.2.3:8080",
            "node1.fox:8080",
            "node1.fox",
        ] {
            assert!(hosts.accepts(ok), "{ok}");
        }
        for bad in [
            "",
            "127.0.0.1:http",
            "evil.example:8080",
            "localhost.evil.example:8080",
            "127.0.0.1.nip.io:8080",
            "node2.fox",
            "node1.fox.evil.example",
        ] {
            assert!(!hosts.accepts(bad), "{bad}");
        }
    }

    #[test]
    fn the_session_cookie_is_found_among_others() {
        let mut headers = HeaderMap::new();
        headers.insert(
            header::COOKIE,
            HeaderValue::from_static("a=1; modbots_session=abc; b=2"),
        );
        assert_eq!(cookie(&headers), Some("abc"));
        headers.insert(
            header::COOKIE,
            HeaderValue::from_static("modbots_sessionx=abc"),
        );
        assert_eq!(cookie(&headers), None);
    }

    #[test]
    fn a_login_needs_the_token_and_opens_a_distinct_session_each_time() {
        let sessions = Sessions::new(Some(Token::new("0123456789abcdef-secret").unwrap()));
        assert!(sessions.login("0123456789abcdef-secreT").is_none());
        assert!(sessions.login("").is_none());
        let (a, sa) = sessions.login("0123456789abcdef-secret").unwrap();
        let (b, sb) = sessions.login("0123456789abcdef-secret\n").unwrap();
        assert_ne!(a, b);
        assert_ne!(sa.csrf, sb.csrf);
        assert_eq!(a.len(), 64);
        assert!(Sessions::new(None).login("anything-at-all-16").is_none());
    }
}
