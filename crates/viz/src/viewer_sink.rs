//! A gRPC sink to a running viewer that never stalls the run.
//!
//! rerun's `GrpcSink` applies backpressure: while no viewer answers, its
//! queue fills, and `send` (and dropping the recording, which flushes without
//! a timeout) blocks for good. Here messages are held back while the viewer is
//! being connected to, forwarded once it answers, and dropped, with one
//! warning, if it does not answer within [`CONNECT_GRACE`] or goes away: the
//! run and the file recording go on.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rerun::external::re_log_types::{BlueprintActivationCommand, LogMsg};
use rerun::sink::{GrpcSink, GrpcSinkConnectionState, LogSink, SinkFlushError};

/// How long a viewer may take to answer before its messages are dropped.
const CONNECT_GRACE: Duration = Duration::from_secs(5);

pub(crate) struct ViewerSink {
    /// Taken out only by `drop`, which leaves an unconnected client to the
    /// process's exit: dropping it would wait forever to deliver its queue.
    inner: Option<GrpcSink>,
    url: String,
    created: Instant,
    held: Mutex<Vec<LogMsg>>,
    connected: AtomicBool,
    warned: AtomicBool,
}

impl ViewerSink {
    pub(crate) fn new(inner: GrpcSink, url: String) -> Self {
        Self {
            inner: Some(inner),
            url,
            created: Instant::now(),
            held: Mutex::new(Vec::new()),
            connected: AtomicBool::new(false),
            warned: AtomicBool::new(false),
        }
    }

    fn sink(&self) -> &GrpcSink {
        self.inner.as_ref().expect("the sink is present until dropped")
    }

    fn held(&self) -> std::sync::MutexGuard<'_, Vec<LogMsg>> {
        self.held.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Where a message goes now.
    fn route(&self) -> Route {
        match self.sink().status() {
            GrpcSinkConnectionState::Connected => {
                self.connected.store(true, Ordering::Relaxed);
                Route::Send
            }
            GrpcSinkConnectionState::Connecting { .. }
                if !self.connected.load(Ordering::Relaxed) && self.created.elapsed() < CONNECT_GRACE =>
            {
                Route::Hold
            }
            _ => {
                if !self.warned.swap(true, Ordering::Relaxed) {
                    let what = if self.connected.load(Ordering::Relaxed) {
                        "lost the viewer at"
                    } else {
                        "no viewer answered at"
                    };
                    eprintln!(
                        "warning: {what} {}; the run and the file recording go on without it",
                        self.url
                    );
                }
                self.held().clear();
                Route::Drop
            }
        }
    }

    fn forward_held(&self) {
        for msg in std::mem::take(&mut *self.held()) {
            self.sink().send(msg);
        }
    }
}

enum Route {
    Send,
    Hold,
    Drop,
}

impl LogSink for ViewerSink {
    fn send(&self, msg: LogMsg) {
        match self.route() {
            Route::Send => {
                self.forward_held();
                self.sink().send(msg);
            }
            Route::Hold => self.held().push(msg),
            Route::Drop => {}
        }
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        // rerun flushes with `Duration::MAX` on drop.
        let deadline = Instant::now().checked_add(timeout);
        loop {
            match self.route() {
                Route::Send => {
                    self.forward_held();
                    return self.sink().flush_blocking(
                        deadline.map_or(Duration::MAX, |d| d.saturating_duration_since(Instant::now())),
                    );
                }
                Route::Drop => return Ok(()),
                Route::Hold if deadline.is_some_and(|d| Instant::now() >= d) => {
                    return Err(SinkFlushError::Timeout);
                }
                Route::Hold => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    }

    fn send_blueprint(&self, blueprint: Vec<LogMsg>, activation_cmd: BlueprintActivationCommand) {
        // Through `send`, so that the blueprint is held back like everything else.
        for msg in blueprint {
            self.send(msg);
        }
        self.send(activation_cmd.into());
    }
}

impl Drop for ViewerSink {
    fn drop(&mut self) {
        if let Some(inner) = self.inner.take()
            && !matches!(inner.status(), GrpcSinkConnectionState::Connected)
        {
            std::mem::forget(inner);
        }
    }
}
