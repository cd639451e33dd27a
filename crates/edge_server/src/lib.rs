//! The edge server: one long-running process that every agent syncs its map with.
//!
//! * [`EdgeServer`] owns the [`net::EdgeLink`] and one [`AgentSession`] per agent id. A session
//!   holds the agent's map as the edge knows it ([`map_sync::MapReplica`]: decoded submaps
//!   merged by id, map operations replayed; for the `periodic` baseline the agent's local
//!   mapping itself, [`map_sync::PeriodicEdge`]), applies up messages strictly in sequence
//!   (duplicates are acknowledged again, a gap is dropped and the agent resends), acknowledges
//!   cumulatively with the map update delay of each message, and answers map requests.
//! * Bad input — truncated, corrupted, oversized, wrong-version envelopes, payloads that do not
//!   decode, messages whose key expression and envelope disagree about the agent — is logged
//!   with the reason and counted; nothing already stored is touched and every other agent
//!   carries on.
//! * With a state directory every applied message is appended to the agent's log before it is
//!   acknowledged, and a restarted server replays the logs: a restart loses nothing.
//! * Loop closing plugs in through [`AgentSession::replica`] (the agent's maps) and
//!   [`EdgeServer::send_map_update`] (a corrected map down to its agent as a `map_update`).

pub mod compare;
pub mod loops;
mod session;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use net::{
    Accounting, AgentCredentials, Direction, EdgeLink, Envelope, MessageKind, SessionOptions,
    TlsFiles,
};
pub use session::{AgentSession, AgentStats, to_submap};

/// Edge failures (a bad message is not one: it is logged and counted).
#[derive(Debug, thiserror::Error)]
pub enum EdgeError {
    #[error(transparent)]
    Net(#[from] net::NetError),
    #[error("config {path}: {why}")]
    Config { path: PathBuf, why: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Everything the server is configured with (`--config FILE`, TOML; `--listen` overrides).
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EdgeConfig {
    pub listen: String,
    /// Largest payload accepted, bytes.
    pub max_message_bytes: usize,
    /// With agents listed, only they can connect, each confined to its own key expressions.
    pub agents: Vec<AgentCredentials>,
    pub tls: Option<TlsFiles>,
    /// Where applied messages are logged (and replayed from on start), and where the maps and
    /// statistics are written on shutdown.
    pub state_dir: Option<PathBuf>,
    /// Further zenoh settings: key → value (written as JSON5).
    pub zenoh: BTreeMap<String, serde_json::Value>,
}

impl Default for EdgeConfig {
    fn default() -> Self {
        Self {
            listen: net::DEFAULT_EDGE_ENDPOINT.to_string(),
            max_message_bytes: net::envelope::DEFAULT_MAX_PAYLOAD_BYTES,
            agents: Vec::new(),
            tls: None,
            state_dir: None,
            zenoh: BTreeMap::new(),
        }
    }
}

impl EdgeConfig {
    pub fn from_file(path: &std::path::Path) -> Result<Self, EdgeError> {
        let text = std::fs::read_to_string(path).map_err(|source| EdgeError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        toml::from_str(&text).map_err(|e| EdgeError::Config {
            path: path.to_path_buf(),
            why: e.to_string(),
        })
    }
}

/// How long the server waits for a message before it looks at the stop flag again.
const POLL: Duration = Duration::from_millis(50);

/// The server; see the crate documentation.
pub struct EdgeServer {
    link: EdgeLink,
    config: EdgeConfig,
    sessions: BTreeMap<u32, AgentSession>,
    /// Rejected messages whose key names no agent.
    pub unattributed_rejections: u64,
    started: Instant,
}

impl std::fmt::Debug for EdgeServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EdgeServer")
            .field("listen", &self.config.listen)
            .field("agents", &self.sessions.keys().collect::<Vec<_>>())
            .finish_non_exhaustive()
    }
}

impl EdgeServer {
    /// Listens, and replays the agents' logs from the state directory, if any.
    pub fn start(config: EdgeConfig) -> Result<Self, EdgeError> {
        let options = SessionOptions {
            tls: config.tls.clone(),
            login: None,
            zenoh_overrides: config
                .zenoh
                .iter()
                .map(|(k, v)| (k.clone(), v.to_string()))
                .collect(),
            max_payload_bytes: config.max_message_bytes,
        };
        let mut sessions = BTreeMap::new();
        if let Some(dir) = &config.state_dir {
            std::fs::create_dir_all(dir).map_err(|source| EdgeError::Io {
                path: dir.clone(),
                source,
            })?;
            sessions = session::restore(dir, config.max_message_bytes)?;
            for (id, s) in &mut sessions {
                // Replayed in order; live hints from now on go to a worker.
                s.set_background_loops(true);
                eprintln!(
                    "edge: agent {id}: restored {} messages (through #{}), {} keyframes, {} points",
                    s.stats.messages,
                    s.applied_through(),
                    s.n_keyframes(),
                    s.n_points()
                );
            }
        }
        let dictionary = config.state_dir.as_ref().map_or_else(
            || std::env::temp_dir().join(format!("edgeslam2-edge-logins-{}", std::process::id())),
            |d| d.join("logins.txt"),
        );
        let link = EdgeLink::listen(
            &config.listen,
            &options,
            &config.agents,
            Some(&dictionary),
            Arc::new(Accounting::new()),
        )?;
        Ok(Self {
            link,
            config,
            sessions,
            unattributed_rejections: 0,
            started: Instant::now(),
        })
    }

    pub fn endpoint(&self) -> &str {
        &self.config.listen
    }

    pub fn sessions(&self) -> &BTreeMap<u32, AgentSession> {
        &self.sessions
    }

    pub fn accounting(&self) -> &Arc<Accounting> {
        self.link.accounting()
    }

    /// Serves until `stop` is set.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<(), EdgeError> {
        while !stop.load(Ordering::Relaxed) {
            self.serve_once(POLL)?;
        }
        Ok(())
    }

    /// Handles at most one message (waiting up to `timeout` for it).
    /// Also sends the corrections of loop verifications that finished meanwhile.
    pub fn serve_once(&mut self, timeout: Duration) -> Result<(), EdgeError> {
        let received = self.link.recv_timeout(timeout)?;
        self.send_finished_loops()?;
        let Some(received) = received else {
            return Ok(());
        };
        match received {
            Ok(envelope) => self.handle(envelope)?,
            Err(rejection) => {
                eprintln!("edge: rejected: {rejection}");
                match rejection.key_agent() {
                    Some(agent) => {
                        self.session(agent).stats.rejected += 1;
                    }
                    None => self.unattributed_rejections += 1,
                }
            }
        }
        Ok(())
    }

    fn session(&mut self, agent: u32) -> &mut AgentSession {
        let log_dir = self.config.state_dir.clone();
        self.sessions.entry(agent).or_insert_with(|| {
            let mut session = AgentSession::new(agent, log_dir.as_deref());
            session.set_background_loops(true);
            session
        })
    }

    /// Map updates of loop corrections that finished on their workers.
    fn send_finished_loops(&mut self) -> Result<(), EdgeError> {
        let mut replies = Vec::new();
        for session in self.sessions.values_mut() {
            if session.loops_in_progress() > 0 {
                replies.extend(session.poll_loops(false));
            }
        }
        for reply in replies {
            self.link.send(&reply)?;
        }
        Ok(())
    }

    fn handle(&mut self, envelope: Envelope) -> Result<(), EdgeError> {
        let agent = envelope.agent;
        let replies = self.session(agent).receive(&envelope)?;
        for reply in replies {
            self.link.send(&reply)?;
        }
        Ok(())
    }

    /// Sends `payload` (a [`map_sync::MapUpdate`]) to `agent` as a `map_update`: the way a
    /// corrected map goes back to its agent.
    pub fn send_map_update(&mut self, agent: u32, payload: Vec<u8>) -> Result<(), EdgeError> {
        let envelope = self.session(agent).down(MessageKind::MapUpdate, payload);
        self.link.send(&envelope)?;
        Ok(())
    }

    /// Per-agent statistics and the link's byte counts, as JSON.
    pub fn stats_json(&self) -> serde_json::Value {
        let agents: serde_json::Map<String, serde_json::Value> = self
            .sessions
            .iter()
            .map(|(id, s)| (id.to_string(), s.stats_json()))
            .collect();
        let acc = self.accounting();
        serde_json::json!({
            "endpoint": self.config.listen,
            "uptime_s": self.started.elapsed().as_secs_f64(),
            "bytes_up": acc.total_bytes(Direction::Up),
            "bytes_down": acc.total_bytes(Direction::Down),
            "unattributed_rejections": self.unattributed_rejections,
            "agents": agents,
        })
    }

    /// Writes every agent's maps (`agent-<id>-map-<m>.es2m`, lossless codec containers) and
    /// `stats.json` into the state directory, if there is one.
    pub fn write_state(&self) -> Result<(), EdgeError> {
        let Some(dir) = &self.config.state_dir else {
            return Ok(());
        };
        for (id, s) in &self.sessions {
            s.write_maps(dir, *id)?;
        }
        let path = dir.join("stats.json");
        let text = serde_json::to_string_pretty(&self.stats_json()).unwrap_or_default();
        std::fs::write(&path, text).map_err(|source| EdgeError::Io { path, source })
    }

    pub fn close(self) -> Result<(), EdgeError> {
        self.link.close()?;
        Ok(())
    }
}
