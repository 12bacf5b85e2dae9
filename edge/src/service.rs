//! Running under systemd (`Type=notify`): READY=1 once the cloud has accepted
//! the first session, a STATUS line with the counters, and WATCHDOG=1 pings
//! only while the pipeline shows signs of life, so that a stuck camera or a
//! wedged thread gets the agent restarted. Outside systemd every call is a no-op.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use sd_notify::NotifyState;

use crate::uplink::UplinkStats;

/// The watchdog interval systemd asked for, if any.
pub fn watchdog_interval() -> Option<Duration> {
    let mut usec = 0u64;
    sd_notify::watchdog_enabled(false, &mut usec)
        .then(|| Duration::from_micros(usec))
        .filter(|d| !d.is_zero())
}

pub fn under_systemd() -> bool {
    std::env::var_os("NOTIFY_SOCKET").is_some()
}

fn notify(state: &[NotifyState]) {
    if let Err(e) = sd_notify::notify(false, state) {
        tracing::debug!(error = %e, "sd_notify failed");
    }
}

pub fn stopping() {
    if under_systemd() {
        notify(&[NotifyState::Stopping]);
    }
}

/// Spawns the notifier task; it ends with the runtime.
pub fn spawn_notifier(stats: Arc<UplinkStats>) -> Option<tokio::task::JoinHandle<()>> {
    if !under_systemd() {
        return None;
    }
    let watchdog = watchdog_interval();
    // Half the interval, as sd_watchdog_enabled(3) advises.
    let tick = watchdog.map_or(Duration::from_secs(1), |w| {
        (w / 2).max(Duration::from_millis(50))
    });
    Some(tokio::spawn(async move {
        let mut ready = false;
        let mut last_beat = stats.heartbeat.load(Ordering::Relaxed);
        loop {
            tokio::time::sleep(tick).await;
            if !ready && stats.sessions.load(Ordering::Relaxed) > 0 {
                ready = true;
                notify(&[NotifyState::Ready]);
            }
            let status = format!(
                "sent {} acked {} rejected {} reconnects {}",
                stats.sent.load(Ordering::Relaxed),
                stats.acked.load(Ordering::Relaxed),
                stats.rejected.load(Ordering::Relaxed),
                stats.reconnects.load(Ordering::Relaxed)
            );
            notify(&[NotifyState::Status(&status)]);
            let beat = stats.heartbeat.load(Ordering::Relaxed);
            if watchdog.is_some() {
                if beat != last_beat {
                    notify(&[NotifyState::Watchdog]);
                } else {
                    tracing::warn!("no progress since the last watchdog tick; not pinging");
                }
            }
            last_beat = beat;
        }
    }))
}
