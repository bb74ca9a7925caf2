//! Authentication, one layer: [`require_token`] guards `/ws` and every `/api` route but
//! `/api/health`. The token comes as `?token=` or `Authorization: Bearer`; the lease token of
//! the controller's HTTP requests as `X-Lease-Token` or `?lease=`.

use axum::extract::{Request, State};
use axum::http::{HeaderMap, Uri, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::{ApiError, AppState};
use crate::inbox::secrets_equal;

fn query_value(uri: &Uri, key: &str) -> Option<String> {
    uri.query()?.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=')?;
        (k == key).then(|| v.to_owned())
    })
}

/// The access token of a request: `?token=` or `Authorization: Bearer`.
pub fn request_token(uri: &Uri, headers: &HeaderMap) -> Option<String> {
    query_value(uri, "token").or_else(|| {
        headers
            .get(header::AUTHORIZATION)
            .and_then(|h| h.to_str().ok())
            .and_then(|h| h.strip_prefix("Bearer "))
            .map(|t| t.trim().to_owned())
    })
}

/// The lease token of a request: the `X-Lease-Token` header, else `?lease=`.
pub fn lease_token(uri: &Uri, headers: &HeaderMap) -> Option<String> {
    headers
        .get("x-lease-token")
        .and_then(|h| h.to_str().ok())
        .map(|t| t.trim().to_owned())
        .or_else(|| query_value(uri, "lease"))
}

/// Whether a request carries the session's token.
pub fn check(token: &str, uri: &Uri, headers: &HeaderMap) -> Result<(), ApiError> {
    match request_token(uri, headers) {
        Some(t) if secrets_equal(token, &t) => Ok(()),
        Some(_) => Err(ApiError::WrongToken),
        None => Err(ApiError::NoToken),
    }
}

/// The middleware: refuses a request without the session's token, before any handler runs.
pub async fn require_token(State(state): State<AppState>, req: Request, next: Next) -> Response {
    match check(&state.token, req.uri(), req.headers()) {
        Ok(()) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

/// Whether a WebSocket upgrade's `Origin` may connect: no `Origin` (a native client such as
/// Foxglove desktop or a script; browsers always send one), the server's own origin (the
/// `Host` it was reached at, over http or https), or one of `allowed` (scheme://host:port, from
/// `WAYFASTER_ALLOWED_ORIGINS`). A page on another site cannot open the socket with a token it
/// got hold of, nor ride on a browser that has one.
pub fn origin_allowed(origin: Option<&str>, host: Option<&str>, allowed: &[String]) -> bool {
    let Some(origin) = origin.map(str::trim) else {
        return true;
    };
    let same_host = host.is_some_and(|h| {
        let h = h.trim();
        origin.strip_prefix("http://") == Some(h) || origin.strip_prefix("https://") == Some(h)
    });
    same_host || allowed.iter().any(|a| a.trim_end_matches('/') == origin)
}

/// The extra origins of `WAYFASTER_ALLOWED_ORIGINS` (comma separated), read once.
pub fn allowed_origins() -> &'static [String] {
    static ORIGINS: std::sync::OnceLock<Vec<String>> = std::sync::OnceLock::new();
    ORIGINS.get_or_init(|| {
        std::env::var("WAYFASTER_ALLOWED_ORIGINS")
            .unwrap_or_default()
            .split(',')
            .map(|o| o.trim().trim_end_matches('/').to_owned())
            .filter(|o| !o.is_empty())
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use axum::http::HeaderValue;

    use super::*;

    #[test]
    fn token_from_query_or_header() {
        let mut h = HeaderMap::new();
        let uri: Uri = "/api/x?a=1&token=xyz".parse().unwrap_or_default();
        assert_eq!(request_token(&uri, &h), Some("xyz".into()));
        let bare: Uri = "/api/x".parse().unwrap_or_default();
        assert_eq!(request_token(&bare, &h), None);
        assert_eq!(check("xyz", &bare, &h), Err(ApiError::NoToken));
        h.insert(
            header::AUTHORIZATION,
            HeaderValue::from_static("Bearer abc"),
        );
        assert_eq!(request_token(&bare, &h), Some("abc".into()));
        assert_eq!(check("xyz", &bare, &h), Err(ApiError::WrongToken));
        assert_eq!(check("abc", &bare, &h), Ok(()));
        let lease: Uri = "/api/x?lease=L".parse().unwrap_or_default();
        assert_eq!(lease_token(&lease, &h), Some("L".into()));
    }

    #[test]
    fn only_the_servers_own_origin_or_an_allowed_one_opens_the_socket() {
        let host = Some("robot:8080");
        let allowed = vec!["https://studio.example".to_owned()];
        assert!(origin_allowed(None, host, &[]));
        assert!(origin_allowed(Some("http://robot:8080"), host, &[]));
        assert!(origin_allowed(Some("https://robot:8080"), host, &[]));
        assert!(!origin_allowed(Some("http://evil.example"), host, &[]));
        assert!(!origin_allowed(Some("http://robot:8081"), host, &[]));
        assert!(!origin_allowed(Some("http://robot:8080.evil"), host, &[]));
        assert!(!origin_allowed(Some("null"), host, &[]));
        assert!(origin_allowed(
            Some("https://studio.example"),
            host,
            &allowed
        ));
        assert!(!origin_allowed(Some("https://studio.example"), None, &[]));
    }
}
