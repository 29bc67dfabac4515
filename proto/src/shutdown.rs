//! The stop signal every role's `run` takes. A role stops when the signal is raised, or when
//! every sender is gone (the owner panicked or returned), so no role thread outlives its owner.

use tokio::sync::watch;

/// Raises the signal.
pub type ShutdownSender = watch::Sender<bool>;

/// Receives the signal; cheap to clone, usable from threads and async code alike.
#[derive(Clone, Debug)]
pub struct Shutdown(watch::Receiver<bool>);

impl Shutdown {
    /// A new, lowered signal and the sender that raises it (`sender.send(true)`).
    pub fn new() -> (ShutdownSender, Shutdown) {
        let (tx, rx) = watch::channel(false);
        (tx, Shutdown(rx))
    }

    /// Whether to stop now.
    pub fn is_set(&self) -> bool {
        *self.0.borrow() || self.0.has_changed().is_err()
    }

    /// Waits until it is time to stop.
    pub async fn wait(&mut self) {
        // An error means every sender is gone: stop too.
        let _ = self.0.wait_for(|stop| *stop).await.map(|_| ());
    }
}

impl From<watch::Receiver<bool>> for Shutdown {
    fn from(rx: watch::Receiver<bool>) -> Self {
        Shutdown(rx)
    }
}
