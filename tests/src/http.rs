//! A minimal HTTP/1.1 client over a TCP stream, for the dashboard's tests: every header is the
//! test's to set (Host and Origin included, which ordinary clients manage themselves), and one
//! connection carries one request.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

/// A response: its status, headers (names lower-case) and body (chunked bodies decoded).
#[derive(Debug, Clone)]
pub struct Response {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Response {
    /// The first value of header `name` (lower-case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The body as text.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    /// The body as JSON (panics, showing it, if it is not).
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }
}

/// One request.
#[derive(Debug, Clone)]
pub struct Request<'a> {
    pub method: &'a str,
    pub path: &'a str,
    pub headers: Vec<(String, String)>,
    pub body: Option<Vec<u8>>,
}

impl<'a> Request<'a> {
    /// A GET of `path`.
    pub fn get(path: &'a str) -> Request<'a> {
        Request {
            method: "GET",
            path,
            headers: Vec::new(),
            body: None,
        }
    }

    /// A POST of `body` with content type `kind` to `path`.
    pub fn post(path: &'a str, kind: &str, body: &str) -> Request<'a> {
        Request {
            method: "POST",
            path,
            headers: vec![("content-type".into(), kind.into())],
            body: Some(body.as_bytes().to_vec()),
        }
    }

    /// Adds a header.
    pub fn header(mut self, name: &str, value: &str) -> Request<'a> {
        self.headers.push((name.into(), value.into()));
        self
    }

    fn bytes(&self, address: &str) -> Vec<u8> {
        let mut head = format!("{} {} HTTP/1.1\r\n", self.method, self.path);
        if !self
            .headers
            .iter()
            .any(|(n, _)| n.eq_ignore_ascii_case("host"))
        {
            head.push_str(&format!("host: {address}\r\n"));
        }
        for (n, v) in &self.headers {
            head.push_str(&format!("{n}: {v}\r\n"));
        }
        if let Some(body) = &self.body {
            head.push_str(&format!("content-length: {}\r\n", body.len()));
        }
        head.push_str("connection: close\r\n\r\n");
        let mut bytes = head.into_bytes();
        if let Some(body) = &self.body {
            bytes.extend_from_slice(body);
        }
        bytes
    }
}

fn read_head(reader: &mut impl BufRead) -> (u16, Vec<(String, String)>) {
    let mut line = String::new();
    reader.read_line(&mut line).expect("status line");
    let status = line
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("bad status line {line:?}"));
    let mut headers = Vec::new();
    loop {
        let mut line = String::new();
        reader.read_line(&mut line).expect("header line");
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        let (n, v) = line.split_once(':').expect("header");
        headers.push((n.trim().to_ascii_lowercase(), v.trim().to_string()));
    }
    (status, headers)
}

/// Sends `request` to `address` (host:port) and reads the whole response.
pub fn send(address: &str, request: &Request<'_>) -> Response {
    let mut stream = TcpStream::connect(address).expect("connect to the dashboard");
    stream
        .set_read_timeout(Some(Duration::from_secs(120)))
        .unwrap();
    stream.write_all(&request.bytes(address)).unwrap();
    let mut reader = BufReader::new(stream);
    let (status, headers) = read_head(&mut reader);
    let chunked = headers
        .iter()
        .any(|(n, v)| n == "transfer-encoding" && v.contains("chunked"));
    let mut body = Vec::new();
    if chunked {
        loop {
            let mut size = String::new();
            reader.read_line(&mut size).unwrap();
            let size = usize::from_str_radix(size.trim(), 16).expect("chunk size");
            let mut chunk = vec![0; size + 2];
            reader.read_exact(&mut chunk).unwrap();
            if size == 0 {
                break;
            }
            body.extend_from_slice(&chunk[..size]);
        }
    } else {
        reader.read_to_end(&mut body).unwrap();
    }
    Response {
        status,
        headers,
        body,
    }
}

/// An open event stream (`text/event-stream`): its status and headers, and the events read so
/// far as (event name, data).
pub struct EventStream {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    reader: BufReader<TcpStream>,
    /// Event lines not yet made into an event.
    pending: Vec<u8>,
    /// A line read in part before a read timed out.
    partial: Vec<u8>,
}

impl EventStream {
    /// Opens `request` at `address` as an event stream.
    pub fn open(address: &str, request: &Request<'_>) -> EventStream {
        let mut stream = TcpStream::connect(address).expect("connect to the dashboard");
        stream
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        stream.write_all(&request.bytes(address)).unwrap();
        let mut reader = BufReader::new(stream);
        reader
            .get_mut()
            .set_read_timeout(Some(Duration::from_secs(30)))
            .unwrap();
        let (status, headers) = read_head(&mut reader);
        reader
            .get_mut()
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        EventStream {
            status,
            headers,
            reader,
            pending: Vec::new(),
            partial: Vec::new(),
        }
    }

    /// The first value of header `name` (lower-case).
    pub fn header_value(&self, name: &str) -> Option<String> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.clone())
    }

    /// The next event, waiting at most `timeout`; None if none came, or the stream ended.
    /// Chunk framing is dropped: every event the server writes is one chunk.
    pub fn next(&mut self, timeout: Duration) -> Option<(String, String)> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(end) = find(&self.pending, b"\n\n") {
                let block: Vec<u8> = self.pending.drain(..end + 2).collect();
                let text = String::from_utf8_lossy(&block).into_owned();
                let mut name = String::from("message");
                let mut data = String::new();
                for line in text.lines() {
                    if let Some(n) = line.strip_prefix("event: ") {
                        name = n.to_string();
                    } else if let Some(d) = line.strip_prefix("data: ") {
                        data.push_str(d);
                    }
                }
                if data.is_empty() && name == "message" {
                    // A keep-alive comment, or chunk framing between events.
                    continue;
                }
                return Some((name, data));
            }
            if Instant::now() > deadline {
                return None;
            }
            match self.reader.read_until(b'\n', &mut self.partial) {
                Ok(0) => return None,
                Ok(_) if !self.partial.ends_with(b"\n") => {}
                Ok(_) => {
                    let line =
                        String::from_utf8_lossy(&std::mem::take(&mut self.partial)).into_owned();
                    // Chunk-size lines are hex digits alone; event lines are kept.
                    let bare = line.trim_end();
                    if !bare.is_empty() && bare.bytes().all(|b| b.is_ascii_hexdigit()) {
                        continue;
                    }
                    self.pending
                        .extend_from_slice(line.replace("\r\n", "\n").as_bytes());
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => panic!("event stream: {e}"),
            }
        }
    }
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

/// The CSRF token a dashboard page carries (`<meta name="csrf-token" content="...">`).
pub fn csrf_of(page: &str) -> String {
    let marker = "name=\"csrf-token\" content=\"";
    let at = page
        .find(marker)
        .unwrap_or_else(|| panic!("no CSRF token in {page}"));
    let rest = &page[at + marker.len()..];
    rest[..rest.find('"').expect("a closing quote")].to_string()
}

/// A session on a dashboard without a token, opened by its first page: (cookie, CSRF token).
pub fn session(address: &str) -> (String, String) {
    let page = send(address, &Request::get("/"));
    assert_eq!(page.status, 200, "{}", page.text());
    let cookie = page
        .header("set-cookie")
        .expect("a session cookie")
        .split(';')
        .next()
        .unwrap()
        .to_string();
    (cookie, csrf_of(&page.text()))
}
