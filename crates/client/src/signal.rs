//! Stopping a lore program on Ctrl-C or SIGTERM: the server, the ROS 2 node and the replay all stop the same way.

use std::future::Future;

/// Resolves on Ctrl-C or SIGTERM. The handlers are installed when this is called, not when the future is first
/// polled: a supervisor that sends SIGTERM as soon as the server logs its addresses must get a graceful stop,
/// not the signal's default action.
pub fn shutdown_signal() -> impl Future<Output = ()> + Send + 'static {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let interrupt = signal(SignalKind::interrupt());
        let terminate = signal(SignalKind::terminate());
        async move {
            match (interrupt, terminate) {
                (Ok(mut interrupt), Ok(mut terminate)) => {
                    tokio::select! {
                        _ = interrupt.recv() => {},
                        _ = terminate.recv() => {},
                    }
                }
                (interrupt, terminate) => {
                    let e = interrupt.err().or(terminate.err());
                    tracing::warn!(error = ?e, "cannot listen for SIGINT/SIGTERM; stopping on Ctrl-C only");
                    let _ = tokio::signal::ctrl_c().await;
                }
            }
        }
    }
    #[cfg(not(unix))]
    async {
        let _ = tokio::signal::ctrl_c().await;
    }
}
