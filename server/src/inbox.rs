//! The pipeline's inbox: the one way into the pipeline from the network. A [`Handle`] sends
//! [`Request`]s (a client's [`Op`] with where to answer) over a channel, asks the loop to stop,
//! and reads the two facts the pipeline publishes for the HTTP side: the wall-clock epoch of
//! its clock and who holds the control lease.
//!
//! It depends on the protocol alone, so the WebSocket sink, replay and HTTP reach the pipeline
//! without depending on it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, mpsc};
use std::time::SystemTime;

use protocol::{ClientId, Op, Reply};

/// One request with where to answer.
#[derive(Debug)]
pub struct Request {
    /// Who asks.
    pub client: ClientId,
    /// What.
    pub op: Op,
    /// Where the answer goes (none for fire-and-forget ops).
    pub reply: Option<tokio::sync::oneshot::Sender<Reply>>,
}

/// Who holds the control lease, as the HTTP side sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lease {
    /// The controller's display name.
    pub name: String,
    /// The secret `/control/acquire` gave that client (`lease_token`).
    pub token: String,
}

/// Why a request does not act with the control lease.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LeaseError {
    /// Nobody holds control.
    #[error("not the controller: nobody holds control")]
    Nobody,
    /// The request carries no lease token.
    #[error(
        "not the controller: {holder} holds control; send its lease_token (from \
         /control/acquire) as X-Lease-Token or ?lease="
    )]
    NoToken {
        /// The controller's name.
        holder: String,
    },
    /// The request's lease token is not the controller's.
    #[error("not the controller: {holder} holds control and the lease token is not theirs")]
    WrongToken {
        /// The controller's name.
        holder: String,
    },
}

/// The network's side of the pipeline: send requests, stop it.
#[derive(Debug, Clone)]
pub struct Handle {
    tx: mpsc::Sender<Request>,
    stop: Arc<AtomicBool>,
    epoch: Arc<OnceLock<SystemTime>>,
    lease: Arc<Mutex<Option<Lease>>>,
    takeover_code: Arc<str>,
}

impl Handle {
    /// A handle and the receiving end the pipeline (or a replay) answers.
    pub fn new() -> (Self, mpsc::Receiver<Request>) {
        let (tx, rx) = mpsc::channel();
        let h = Self {
            tx,
            stop: Arc::new(AtomicBool::new(false)),
            epoch: Arc::new(OnceLock::new()),
            lease: Arc::new(Mutex::new(None)),
            takeover_code: format!("{:06}", rand::random::<u32>() % 1_000_000).into(),
        };
        (h, rx)
    }

    /// The confirm code of a forced takeover while the controller is still heard from: the
    /// server prints it on its terminal, so only someone there (at the robot) can give it.
    pub fn takeover_code(&self) -> &str {
        &self.takeover_code
    }

    /// Sends a request that needs no answer.
    pub fn tell(&self, client: ClientId, op: Op) {
        let _ = self.tx.send(Request {
            client,
            op,
            reply: None,
        });
    }

    /// Sends a request and waits (asynchronously) for the answer.
    pub async fn ask(&self, client: ClientId, op: Op) -> Reply {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let request = Request {
            client,
            op,
            reply: Some(tx),
        };
        if self.tx.send(request).is_err() {
            return Reply::Error("the pipeline has stopped".into());
        }
        rx.await
            .unwrap_or_else(|_| Reply::Error("the pipeline has stopped".into()))
    }

    /// Asks the loop to stop at its next iteration.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// Whether a stop was asked for.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// The wall-clock time of source time 0, once the loop runs (at `speed` 1, data stamped
    /// `t` exists from `epoch + t` on).
    pub fn epoch(&self) -> Option<SystemTime> {
        self.epoch.get().copied()
    }

    /// Records the epoch (the pipeline, once, when its loop starts).
    pub fn set_epoch(&self, epoch: SystemTime) {
        let _ = self.epoch.set(epoch);
    }

    /// Publishes who holds the lease (the pipeline, after every request).
    pub fn publish_lease(&self, lease: Option<Lease>) {
        if let Ok(mut l) = self.lease.lock()
            && *l != lease
        {
            *l = lease;
        }
    }

    /// Whether `token` is the lease token of the client that holds control now.
    pub fn check_lease(&self, token: Option<&str>) -> Result<(), LeaseError> {
        let lease = self.lease.lock().map(|l| l.clone()).unwrap_or(None);
        match (lease, token) {
            (None, _) => Err(LeaseError::Nobody),
            (Some(l), None) => Err(LeaseError::NoToken { holder: l.name }),
            (Some(l), Some(t)) if secrets_equal(&l.token, t) => Ok(()),
            (Some(l), Some(_)) => Err(LeaseError::WrongToken { holder: l.name }),
        }
    }
}

impl Handle {
    /// Whether a request carrying `token` may do a global action (switch every client to a
    /// replay or back to live): it carries the controller's lease token, or nobody controls.
    pub fn check_lease_if_held(&self, token: Option<&str>) -> Result<(), LeaseError> {
        match self.check_lease(token) {
            Err(LeaseError::Nobody) => Ok(()),
            other => other,
        }
    }
}

/// Compares two secrets in constant time (for equal lengths).
pub fn secrets_equal(a: &str, b: &str) -> bool {
    use subtle::ConstantTimeEq as _;
    a.len() == b.len() && bool::from(a.as_bytes().ct_eq(b.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lease_token_is_checked() {
        let (h, _rx) = Handle::new();
        assert_eq!(h.check_lease(Some("x")), Err(LeaseError::Nobody));
        h.publish_lease(Some(Lease {
            name: "ann".into(),
            token: "s3cret".into(),
        }));
        assert_eq!(h.check_lease(Some("s3cret")), Ok(()));
        assert!(matches!(
            h.check_lease(None),
            Err(LeaseError::NoToken { holder }) if holder == "ann"
        ));
        assert!(matches!(
            h.check_lease(Some("s3cre")),
            Err(LeaseError::WrongToken { .. })
        ));
        assert!(!secrets_equal("a", "b") && secrets_equal("ab", "ab"));
        assert_eq!(h.check_lease_if_held(Some("s3cret")), Ok(()));
        assert!(h.check_lease_if_held(None).is_err());
        h.publish_lease(None);
        assert_eq!(h.check_lease_if_held(None), Ok(()));
    }
}
