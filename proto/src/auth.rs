//! A shared secret for every modbots gRPC service.
//!
//! Services bind loopback by default, where only this machine's users can reach them. Anything
//! else (a cluster node's address, `0.0.0.0`) is reachable by whoever shares the network, so
//! there a token is required: servers check it on every call, clients present it. The token
//! travels as `authorization: Bearer <token>` metadata. It comes from a file (`--token-file`)
//! or the `MODBOTS_TOKEN` environment variable, never from the command line, where other users
//! could read it in the process list.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::{Request, Status};

/// The environment variable that holds the token when no file is given.
pub const TOKEN_ENV: &str = "MODBOTS_TOKEN";

/// The metadata key the token travels under.
const HEADER: &str = "authorization";

/// A shared secret: printable ASCII without spaces, at least 16 characters. It keeps the
/// metadata value it travels as, so checking a call allocates nothing.
#[derive(Clone)]
pub struct Token {
    text: Arc<str>,
    header: MetadataValue<Ascii>,
}

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(<hidden>)")
    }
}

impl Token {
    /// The shortest token accepted: shorter ones are guessable.
    pub const MIN_LEN: usize = 16;

    /// Checks a token's text (surrounding whitespace, e.g. a file's final newline, is dropped).
    pub fn new(text: &str) -> Result<Token, String> {
        let t = text.trim();
        if t.len() < Self::MIN_LEN {
            return Err(format!(
                "the token has {} characters; at least {} are required",
                t.len(),
                Self::MIN_LEN
            ));
        }
        if let Some(c) = t.chars().find(|c| !c.is_ascii_graphic()) {
            return Err(format!(
                "the token contains {c:?}; only printable ASCII without spaces is allowed"
            ));
        }
        let header = format!("Bearer {t}")
            .parse()
            .expect("printable ASCII is valid metadata");
        Ok(Token {
            text: t.into(),
            header,
        })
    }

    /// The token from `file` if given, else from `MODBOTS_TOKEN`, else none.
    pub fn load(file: Option<&Path>) -> Result<Option<Token>, String> {
        if let Some(path) = file {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read the token file {}: {e}", path.display()))?;
            return Token::new(&text)
                .map(Some)
                .map_err(|e| format!("{}: {e}", path.display()));
        }
        match std::env::var(TOKEN_ENV) {
            Ok(text) if !text.trim().is_empty() => Token::new(&text)
                .map(Some)
                .map_err(|e| format!("{TOKEN_ENV}: {e}")),
            _ => Ok(None),
        }
    }

    /// The token's text (to hand to a child process through its environment).
    pub fn expose(&self) -> &str {
        &self.text
    }

    fn header(&self) -> MetadataValue<Ascii> {
        self.header.clone()
    }

    /// Compares in time independent of where the texts differ.
    fn matches(&self, presented: &[u8]) -> bool {
        let expected = self.header.as_bytes();
        expected.len() == presented.len()
            && expected
                .iter()
                .zip(presented)
                .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                == 0
    }
}

/// Refuses to serve on an address other machines can reach without a token.
pub fn check_exposure(addr: SocketAddr, token: Option<&Token>) -> Result<(), String> {
    if token.is_none() && !addr.ip().is_loopback() {
        return Err(format!(
            "{addr} is reachable from other machines, so a token is required: give \
             --token-file FILE or set {TOKEN_ENV} (or listen on 127.0.0.1)"
        ));
    }
    Ok(())
}

/// Server side: lets a call through only with the right token (every call, when no token is
/// configured).
#[derive(Clone, Debug)]
pub struct RequireToken(pub Option<Token>);

impl Interceptor for RequireToken {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(token) = &self.0 else {
            return Ok(request);
        };
        match request.metadata().get(HEADER) {
            Some(v) if token.matches(v.as_bytes()) => Ok(request),
            Some(_) => Err(Status::unauthenticated("wrong token")),
            None => Err(Status::unauthenticated(format!(
                "this server requires a token: give the client --token-file FILE or set {TOKEN_ENV}"
            ))),
        }
    }
}

/// Client side: presents the token (if any) on every call.
#[derive(Clone, Debug, Default)]
pub struct PresentToken(Option<MetadataValue<Ascii>>);

impl PresentToken {
    /// Presents `token`, or nothing.
    pub fn new(token: Option<&Token>) -> PresentToken {
        PresentToken(token.map(Token::header))
    }
}

impl Interceptor for PresentToken {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            request.metadata_mut().insert(HEADER, v.clone());
        }
        Ok(request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn token() -> Token {
        Token::new("0123456789abcdef-secret\n").unwrap()
    }

    #[test]
    fn tokens_are_checked_when_made() {
        assert!(Token::new("short").unwrap_err().contains("at least 16"));
        assert!(
            Token::new("0123456789 abcdef")
                .unwrap_err()
                .contains("printable ASCII")
        );
        assert_eq!(token().expose(), "0123456789abcdef-secret");
        assert_eq!(format!("{:?}", token()), "Token(<hidden>)");
    }

    #[test]
    fn the_server_side_accepts_only_the_right_token() {
        let mut server = RequireToken(Some(token()));
        let status = server.call(Request::new(())).unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
        assert!(status.message().contains(TOKEN_ENV));

        let wrong = Token::new("0123456789abcdef-secreT").unwrap();
        let request = PresentToken::new(Some(&wrong))
            .call(Request::new(()))
            .unwrap();
        assert_eq!(
            server.call(request).unwrap_err().code(),
            tonic::Code::Unauthenticated
        );

        let request = PresentToken::new(Some(&token()))
            .call(Request::new(()))
            .unwrap();
        assert!(server.call(request).is_ok());
        // No token configured: every call passes.
        assert!(RequireToken(None).call(Request::new(())).is_ok());
    }

    #[test]
    fn only_loopback_may_go_without_a_token() {
        let loopback: SocketAddr = "127.0.0.1:50061".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:50061".parse().unwrap();
        assert!(check_exposure(loopback, None).is_ok());
        assert!(check_exposure(any, None).unwrap_err().contains("token"));
        assert!(check_exposure(any, Some(&token())).is_ok());
        assert!(check_exposure("[::1]:1".parse().unwrap(), None).is_ok());
    }
}
