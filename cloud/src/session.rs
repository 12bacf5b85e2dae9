//! Live and recently ended sessions, as `/sessions` shows them.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use serde::Serialize;

use crate::limits::ENDED_SESSIONS_KEPT;
use crate::{CloudError, CloudResult};

#[derive(Debug, Default)]
pub struct SessionStats {
    pub frames_ok: AtomicU64,
    pub frames_duplicate: AtomicU64,
    pub frames_rejected: AtomicU64,
    pub color_bytes: AtomicU64,
    pub depth_bytes: AtomicU64,
    pub edge_dropped_total: AtomicU64,
    pub active: AtomicBool,
}

#[derive(Debug)]
pub struct Session {
    pub session_id: String,
    pub robot_id: String,
    pub run_id: u64,
    pub peer: String,
    pub started_unix_ms: u64,
    pub dump_dir: String,
    pub stats: Arc<SessionStats>,
    pub last_error: Mutex<Option<String>>,
}

#[derive(Debug, Serialize)]
pub struct SessionView {
    pub session_id: String,
    pub robot_id: String,
    pub run_id: u64,
    pub peer: String,
    pub started_unix_ms: u64,
    pub active: bool,
    pub frames_ok: u64,
    pub frames_duplicate: u64,
    pub frames_rejected: u64,
    pub color_bytes: u64,
    pub depth_bytes: u64,
    pub edge_dropped_total: u64,
    pub dump_dir: String,
    pub last_error: Option<String>,
}

#[derive(Default)]
pub struct SessionRegistry {
    sessions: Mutex<BTreeMap<u64, Arc<Session>>>,
    next_id: AtomicU64,
}

impl SessionRegistry {
    pub fn next_id(&self) -> u64 {
        self.next_id.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// Registers a session unless `max_active` are streaming already; forgets
    /// the oldest ended sessions beyond [`ENDED_SESSIONS_KEPT`].
    pub fn try_insert(&self, id: u64, session: Arc<Session>, max_active: usize) -> CloudResult<()> {
        let mut sessions = self.lock();
        let active = sessions
            .values()
            .filter(|s| s.stats.active.load(Ordering::Relaxed))
            .count();
        if active >= max_active {
            return Err(CloudError::ResourceExhausted(format!(
                "{active} sessions are streaming, the limit (--max-sessions) is {max_active}"
            )));
        }
        sessions.insert(id, session);
        let ended: Vec<u64> = sessions
            .iter()
            .filter(|(_, s)| !s.stats.active.load(Ordering::Relaxed))
            .map(|(id, _)| *id)
            .collect();
        for id in ended
            .iter()
            .take(ended.len().saturating_sub(ENDED_SESSIONS_KEPT))
        {
            sessions.remove(id);
        }
        Ok(())
    }

    pub fn active(&self) -> usize {
        self.lock()
            .values()
            .filter(|s| s.stats.active.load(Ordering::Relaxed))
            .count()
    }

    pub fn views(&self) -> Vec<SessionView> {
        self.lock().values().map(|s| s.view()).collect()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<u64, Arc<Session>>> {
        self.sessions.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Session {
    pub fn set_error(&self, e: String) {
        *self.last_error.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
    }

    pub fn view(&self) -> SessionView {
        let s = &self.stats;
        SessionView {
            session_id: self.session_id.clone(),
            robot_id: self.robot_id.clone(),
            run_id: self.run_id,
            peer: self.peer.clone(),
            started_unix_ms: self.started_unix_ms,
            active: s.active.load(Ordering::Relaxed),
            frames_ok: s.frames_ok.load(Ordering::Relaxed),
            frames_duplicate: s.frames_duplicate.load(Ordering::Relaxed),
            frames_rejected: s.frames_rejected.load(Ordering::Relaxed),
            color_bytes: s.color_bytes.load(Ordering::Relaxed),
            depth_bytes: s.depth_bytes.load(Ordering::Relaxed),
            edge_dropped_total: s.edge_dropped_total.load(Ordering::Relaxed),
            dump_dir: self.dump_dir.clone(),
            last_error: self
                .last_error
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone(),
        }
    }
}
