//! The one HTTP error type: every refusal of every route is an [`ApiError`], answered with its
//! status and the body `{"ok": false, "error": MESSAGE}`.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

/// Why a request was refused; the message says what to do instead.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ApiError {
    /// No token on a route that needs one (401).
    #[error("token required: add ?token=TOKEN or an Authorization: Bearer header")]
    NoToken,
    /// A token that is not the session's (401).
    #[error("wrong token")]
    WrongToken,
    /// A malformed request (400).
    #[error("{0}")]
    BadRequest(String),
    /// The request needs the control lease (403).
    #[error("{0}")]
    Forbidden(String),
    /// Nothing of that name (404).
    #[error("{0}")]
    NotFound(String),
    /// The request clashes with the session's state (409).
    #[error("{0}")]
    Conflict(String),
    /// The request is well formed but cannot be carried out (422).
    #[error("{0}")]
    Unprocessable(String),
    /// The server failed (500).
    #[error("{0}")]
    Internal(String),
    /// The server is at one of its bounds (503).
    #[error("{0}")]
    Unavailable(String),
}

impl ApiError {
    /// The HTTP status of this error.
    pub fn status(&self) -> StatusCode {
        match self {
            Self::NoToken | Self::WrongToken => StatusCode::UNAUTHORIZED,
            Self::BadRequest(_) => StatusCode::BAD_REQUEST,
            Self::Forbidden(_) => StatusCode::FORBIDDEN,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::Unprocessable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::json!({"ok": false, "error": self.to_string()});
        (self.status(), axum::Json(body)).into_response()
    }
}

impl From<tokio::task::JoinError> for ApiError {
    fn from(e: tokio::task::JoinError) -> Self {
        Self::Internal(e.to_string())
    }
}
