//! The iceoryx2 services of the mobile side and thin ports over them. Every data service is
//! paired with an event service of the same name so that readers sleep until something
//! arrives instead of polling.
//!
//! | service | payload | quality of service |
//! |---|---|---|
//! | `frames` | grey image (`[u8]`) + [`FrameHeader`] | 8 frames buffered, oldest overwritten |
//! | `keyframes` | [`ToMapper`] bytes | 32 buffered, never blocks the tracker |
//! | `snapshots` | [`SnapshotMessage`] bytes | latest only (history 1, buffer 1, overwrite) |
//! | `steps` | [`StepRecord`] bytes | 256 buffered, never blocks local mapping (gaps counted) |
//! | `poses` | [`PoseMessage`] | 64 buffered, oldest overwritten |
//! | `heartbeats` | [`Heartbeat`] | 64 buffered, oldest overwritten |
//! | `abort` | event | local mapping stops its step early |
//!
//! Everything is generic over the iceoryx2 service variant: `ipc::Service` (shared memory,
//! between processes) and `local::Service` (inside one process, for tests).
//!
//! [`FrameHeader`]: crate::messages::FrameHeader
//! [`ToMapper`]: crate::messages::ToMapper
//! [`SnapshotMessage`]: crate::messages::SnapshotMessage
//! [`StepRecord`]: crate::messages::StepRecord
//! [`PoseMessage`]: crate::messages::PoseMessage
//! [`Heartbeat`]: crate::messages::Heartbeat

use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use crate::IpcError;
use crate::messages::{FrameHeader, Heartbeat, PoseMessage};

/// Frames buffered for the tracker; a tracker that falls further behind loses the oldest.
const FRAME_BUFFER: usize = 8;
/// Messages buffered for local mapping: tracking sends at most one keyframe per mapping step,
/// so this never fills unless local mapping is dead (then a resume replaces what was lost).
const KEYFRAME_BUFFER: usize = 32;
/// Step records buffered for the sync role: local mapping makes a few a second, and the sync
/// role drains them at every turn of its loop; 256 covers a sync role stalled for a minute.
const STEP_BUFFER: usize = 256;
/// Step records are small (a retired map is the exception: the buffer grows for it).
const INITIAL_STEP_BYTES: usize = 64 << 10;
const POSE_BUFFER: usize = 64;
const HEARTBEAT_BUFFER: usize = 64;
/// Ports per service: restarted roles open new ports before the dead ones are cleaned up.
const MAX_PORTS: usize = 16;
/// Initial slice sizes; slices grow by powers of two when a message is larger.
const INITIAL_MESSAGE_BYTES: usize = 1 << 20;

/// Which iceoryx2 instance to use: its files are named `iox2_<instance>_…`, so concurrent runs
/// (tests) with different instances never see each other.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instance {
    pub name: String,
}

/// Where iceoryx2 keeps its node and service files (see [`Instance::config`]).
pub const ROOT_DIR: &str = "/dev/shm/edgeslam2-iceoryx2/";

impl Instance {
    pub const DEFAULT: &'static str = "edgeslam2";

    pub fn new(name: impl Into<String>) -> Result<Self, IpcError> {
        let name = name.into();
        if name.is_empty()
            || name.len() > 64
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(IpcError::BadInstance {
                why: format!("`{name}`: use 1 to 64 letters, digits, `-` or `_`"),
            });
        }
        Ok(Self { name })
    }

    /// The file-name prefix of everything this instance creates.
    pub fn prefix(&self) -> String {
        format!("iox2_{}_", self.name)
    }

    pub fn config(&self) -> Result<Config, IpcError> {
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(self.prefix().as_bytes()).map_err(|e| IpcError::BadInstance {
                why: format!("{e:?}"),
            })?;
        // iceoryx2's node and service files (not the shared memory) on tmpfs too: under its
        // default /tmp/iceoryx2 (ext4 here) a restarted camera's cleanup of its dead node took
        // 30-60 ms of file operations (fchmod alone up to 3 ms each, strace), most of the
        // restart's pose gap (issue 24).
        let root = iceoryx2::prelude::Path::new(ROOT_DIR.as_bytes()).map_err(|e| {
            IpcError::BadInstance {
                why: format!("{ROOT_DIR}: {e:?}"),
            }
        })?;
        config.global.set_root_path(&root);
        Ok(config)
    }

    /// Where iceoryx2 keeps its non-shared-memory files.
    pub fn root_dir(&self) -> PathBuf {
        match self.config() {
            Ok(c) => PathBuf::from(c.global.root_path().to_string()),
            Err(_) => PathBuf::from("/tmp/iceoryx2"),
        }
    }

    /// Files of this instance under /dev/shm and the iceoryx2 root directory (none after a
    /// clean exit).
    pub fn leftover_files(&self) -> Vec<PathBuf> {
        let prefix = self.prefix();
        let mut found = Vec::new();
        for dir in [PathBuf::from("/dev/shm"), self.root_dir()] {
            collect_prefixed(&dir, &prefix, &mut found);
        }
        found.sort();
        // The root directory is under /dev/shm ([`ROOT_DIR`]): its files are found twice.
        found.dedup();
        found
    }

    /// Removes iceoryx2's per-instance node counter segment, which it keeps on purpose across
    /// runs; only when no node of the instance is alive (so after a clean exit nothing of
    /// the run stays in /dev/shm).
    pub fn remove_counter_if_unused(&self) -> Result<bool, IpcError> {
        let config = self.config()?;
        let mut alive = 0;
        Node::<ipc::Service>::list(&config, |state| {
            if !matches!(state, NodeState::Dead(_)) {
                alive += 1;
            }
            CallbackProgression::Continue
        })
        .map_err(|e| IpcError::iceoryx("listing nodes", e))?;
        if alive > 0 {
            return Ok(false);
        }
        // SAFETY: iceoryx2 requires that no process uses the instance; none has a node (just
        // checked) and every role of this instance was started and stopped by the caller.
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }
            .map_err(|e| IpcError::iceoryx("removing the node counter segment", e))
    }

    /// Removes what dead processes of this instance left behind (segments, node records).
    /// Returns how many dead nodes were cleaned up, orphaned node records included (see
    /// `Instance::remove_orphan_nodes`). For when no process of the instance is starting:
    /// before a run's roles start and after they stopped.
    pub fn remove_stale(&self) -> Result<usize, IpcError> {
        check_shared_memory()?;
        let config = self.config()?;
        let mut cleaned = 0;
        let listed = Node::<ipc::Service>::list(&config, |state| {
            if let NodeState::Dead(view) = state
                && view.try_remove_stale_resources().is_ok()
            {
                cleaned += 1;
            }
            CallbackProgression::Continue
        });
        listed.map_err(|e| IpcError::iceoryx("listing nodes", e))?;
        Ok(cleaned + self.remove_orphan_nodes(&config)?)
    }

    /// Removes the node records of this instance that iceoryx2's dead-node cleanup leaves
    /// behind, each of them from a process killed while a node was being created or cleaned
    /// up (both seen in 120 runs of the kill test, `no_shared_memory_left_behind`):
    ///
    /// - a node directory with the node's details but no monitoring token: `Node::list` finds
    ///   nodes by that token, so no cleanup ever sees it (the next start listed 6 of the killed
    ///   run's 7 nodes; one `iox2_…_node.details` outlived the run and failed the test);
    /// - a monitoring token whose node has no details any more: listed as dead, but its
    ///   cleanup fails (`ResourcesAlreadyCleanedUp`) and leaves the token and a port tag.
    ///
    /// Removes every file of a node of this instance that is not alive (a directory only if
    /// every file in it carries this instance's prefix); returns how many nodes.
    fn remove_orphan_nodes(&self, config: &Config) -> Result<usize, IpcError> {
        let mut alive = std::collections::HashSet::new();
        Node::<ipc::Service>::list(config, |state| {
            // Undefined (parts missing) is what such a record usually lists as; inaccessible
            // ones may be alive.
            if matches!(state, NodeState::Alive(_) | NodeState::Inaccessible(_)) {
                alive.insert(state.node_id().value().to_string());
            }
            CallbackProgression::Continue
        })
        .map_err(|e| IpcError::iceoryx("listing nodes", e))?;
        let prefix = self.prefix();
        let nodes = PathBuf::from(config.global.node_dir().to_string());
        let Ok(entries) = std::fs::read_dir(&nodes) else {
            return Ok(0);
        };
        let mut removed = std::collections::HashSet::new();
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if entry.file_type().is_ok_and(|t| t.is_dir()) {
                if alive.contains(&name) {
                    continue;
                }
                let Ok(files) = std::fs::read_dir(entry.path()) else {
                    continue;
                };
                let files: Vec<_> = files.flatten().collect();
                let ours = !files.is_empty()
                    && files
                        .iter()
                        .all(|f| f.file_name().to_string_lossy().starts_with(&prefix));
                if !ours {
                    continue;
                }
                for f in &files {
                    let _ = std::fs::remove_file(f.path());
                }
                if std::fs::remove_dir(entry.path()).is_ok() {
                    removed.insert(name);
                }
            } else if let Some(id) = name
                .strip_prefix(&prefix)
                .and_then(|rest| rest.split_once(".node_monitor"))
                .map(|(id, _)| id.to_string())
                && !alive.contains(&id)
                && std::fs::remove_file(entry.path()).is_ok()
            {
                removed.insert(id);
            }
        }
        Ok(removed.len())
    }
}

fn collect_prefixed(dir: &Path, prefix: &str, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name.to_string_lossy().starts_with(prefix) {
            found.push(path.clone());
        }
        if entry.file_type().is_ok_and(|t| t.is_dir()) {
            collect_prefixed(&path, prefix, found);
        }
    }
}

/// Shared memory is where iceoryx2 puts its segments; without /dev/shm nothing works, and the
/// error should say so rather than come out of the middle of iceoryx2.
pub fn check_shared_memory() -> Result<(), IpcError> {
    let shm = Path::new("/dev/shm");
    let writable =
        shm.is_dir() && std::fs::metadata(shm).is_ok_and(|m| !m.permissions().readonly()) && {
            let probe = shm.join(format!("edgeslam2_probe_{}", std::process::id()));
            let ok = std::fs::write(&probe, b"").is_ok();
            let _ = std::fs::remove_file(&probe);
            ok
        };
    if writable {
        Ok(())
    } else {
        Err(IpcError::NoSharedMemory)
    }
}

/// `ipc` services live in shared memory; `local` ones in the process heap.
pub fn uses_shared_memory<S: Service>() -> bool {
    let name = std::any::type_name::<S>();
    name == std::any::type_name::<ipc::Service>()
        || name == std::any::type_name::<ipc_threadsafe::Service>()
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(&format!("edgeslam2/{name}")).map_err(|e| IpcError::iceoryx("service name", e))
}

/// One iceoryx2 node and the service builders of the mobile side.
pub struct Transport<S: Service> {
    node: Node<S>,
}

impl<S: Service> Debug for Transport<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transport")
            .field("node", &self.node.name())
            .finish()
    }
}

/// Publishes byte messages with header `H` and wakes the readers.
pub struct BytesSender<S: Service, H: Debug + ZeroCopySend + Copy + Default + 'static> {
    publisher: Publisher<S, [u8], H>,
    notifier: Notifier<S>,
}

/// Receives byte messages with header `H`.
pub struct BytesReceiver<S: Service, H: Debug + ZeroCopySend + Copy + Default + 'static> {
    subscriber: Subscriber<S, [u8], H>,
    listener: Listener<S>,
}

/// Publishes fixed-size values and wakes the readers.
pub struct ValueSender<S: Service, T: Debug + ZeroCopySend + Copy + 'static> {
    publisher: Publisher<S, T, ()>,
    notifier: Notifier<S>,
}

/// Receives fixed-size values.
pub struct ValueReceiver<S: Service, T: Debug + ZeroCopySend + Copy + 'static> {
    subscriber: Subscriber<S, T, ()>,
    listener: Listener<S>,
}

/// Notifies an event.
pub struct EventSender<S: Service> {
    notifier: Notifier<S>,
}

/// Waits for an event.
pub struct EventReceiver<S: Service> {
    listener: Listener<S>,
}

#[derive(Clone, Copy)]
struct Qos {
    buffer: usize,
    history: usize,
    overflow: bool,
}

const FRAMES: Qos = Qos {
    buffer: FRAME_BUFFER,
    history: 0,
    overflow: true,
};
const KEYFRAMES: Qos = Qos {
    buffer: KEYFRAME_BUFFER,
    history: 0,
    overflow: false,
};
const SNAPSHOTS: Qos = Qos {
    buffer: 1,
    history: 1,
    overflow: true,
};
const STEPS: Qos = Qos {
    buffer: STEP_BUFFER,
    history: 0,
    overflow: false,
};
const POSES: Qos = Qos {
    buffer: POSE_BUFFER,
    history: 0,
    overflow: true,
};
const HEARTBEATS: Qos = Qos {
    buffer: HEARTBEAT_BUFFER,
    history: 0,
    overflow: true,
};

impl<S: Service> Transport<S> {
    /// A node of `instance` named after the role (for `iox2 node list`).
    pub fn new(instance: &Instance, role: &str) -> Result<Self, IpcError> {
        if uses_shared_memory::<S>() {
            check_shared_memory()?;
        }
        let config = instance.config()?;
        let name = NodeName::new(role).map_err(|e| IpcError::iceoryx("node name", e))?;
        let node = NodeBuilder::new()
            .config(&config)
            .name(&name)
            // Roles watch for SIGINT/SIGTERM themselves ([`Transport::termination_requested`]).
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<S>()
            .map_err(|e| IpcError::iceoryx("creating the node", e))?;
        Ok(Self { node })
    }

    /// SIGINT or SIGTERM arrived (checked without sleeping).
    pub fn termination_requested(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }

    // Two builders for what is one service shape: iceoryx2 opens slice and sized payloads
    // through different impls, so a single generic over the payload does not compile.
    fn bytes_service<H: Debug + ZeroCopySend + Copy + Default + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u8], H>, IpcError>
    {
        self.node
            .service_builder(&service_name(name)?)
            .publish_subscribe::<[u8]>()
            .user_header::<H>()
            .subscriber_max_buffer_size(qos.buffer)
            .history_size(qos.history)
            .enable_safe_overflow(qos.overflow)
            .max_publishers(MAX_PORTS)
            .max_subscribers(MAX_PORTS)
            .max_nodes(4 * MAX_PORTS)
            .open_or_create()
            .map_err(|e| IpcError::iceoryx(name, e))
    }

    fn value_service<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, T, ()>, IpcError>
    {
        self.node
            .service_builder(&service_name(name)?)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(qos.buffer)
            .history_size(qos.history)
            .enable_safe_overflow(qos.overflow)
            .max_publishers(MAX_PORTS)
            .max_subscribers(MAX_PORTS)
            .max_nodes(4 * MAX_PORTS)
            .open_or_create()
            .map_err(|e| IpcError::iceoryx(name, e))
    }

    fn event_service(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<S>, IpcError> {
        self.node
            .service_builder(&service_name(&format!("{name}/event"))?)
            .event()
            .max_notifiers(MAX_PORTS)
            .max_listeners(MAX_PORTS)
            .max_nodes(4 * MAX_PORTS)
            .open_or_create()
            .map_err(|e| IpcError::iceoryx(name, e))
    }

    /// What wakes the readers of `name`.
    fn notifier(&self, name: &str) -> Result<Notifier<S>, IpcError> {
        self.event_service(name)?
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::iceoryx(name, e))
    }

    /// What a reader of `name` sleeps on.
    fn listener(&self, name: &str) -> Result<Listener<S>, IpcError> {
        self.event_service(name)?
            .listener_builder()
            .create()
            .map_err(|e| IpcError::iceoryx(name, e))
    }

    fn bytes_sender<H: Debug + ZeroCopySend + Copy + Default + 'static>(
        &self,
        name: &str,
        qos: Qos,
        initial_bytes: usize,
    ) -> Result<BytesSender<S, H>, IpcError> {
        let publisher = self
            .bytes_service::<H>(name, qos)?
            .publisher_builder()
            .initial_max_slice_len(initial_bytes)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| IpcError::iceoryx(name, e))?;
        Ok(BytesSender {
            publisher,
            notifier: self.notifier(name)?,
        })
    }

    fn bytes_receiver<H: Debug + ZeroCopySend + Copy + Default + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<BytesReceiver<S, H>, IpcError> {
        let subscriber = self
            .bytes_service::<H>(name, qos)?
            .subscriber_builder()
            .create()
            .map_err(|e| IpcError::iceoryx(name, e))?;
        Ok(BytesReceiver {
            subscriber,
            listener: self.listener(name)?,
        })
    }

    fn value_sender<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<ValueSender<S, T>, IpcError> {
        let publisher = self
            .value_service::<T>(name, qos)?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| IpcError::iceoryx(name, e))?;
        Ok(ValueSender {
            publisher,
            notifier: self.notifier(name)?,
        })
    }

    fn value_receiver<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<ValueReceiver<S, T>, IpcError> {
        let subscriber = self
            .value_service::<T>(name, qos)?
            .subscriber_builder()
            .create()
            .map_err(|e| IpcError::iceoryx(name, e))?;
        Ok(ValueReceiver {
            subscriber,
            listener: self.listener(name)?,
        })
    }

    pub fn frame_sender(
        &self,
        max_image_bytes: usize,
    ) -> Result<BytesSender<S, FrameHeader>, IpcError> {
        self.bytes_sender("frames", FRAMES, max_image_bytes.max(1))
    }
    pub fn frame_receiver(&self) -> Result<BytesReceiver<S, FrameHeader>, IpcError> {
        self.bytes_receiver("frames", FRAMES)
    }
    /// Subscribers of the frames service (the camera waits for the tracker before frame 0).
    pub fn frame_subscribers(&self) -> Result<usize, IpcError> {
        Ok(self
            .bytes_service::<FrameHeader>("frames", FRAMES)?
            .dynamic_config()
            .number_of_subscribers())
    }
    pub fn keyframe_sender(&self) -> Result<BytesSender<S, ()>, IpcError> {
        self.bytes_sender("keyframes", KEYFRAMES, INITIAL_MESSAGE_BYTES)
    }
    pub fn keyframe_receiver(&self) -> Result<BytesReceiver<S, ()>, IpcError> {
        self.bytes_receiver("keyframes", KEYFRAMES)
    }
    pub fn snapshot_sender(&self) -> Result<BytesSender<S, ()>, IpcError> {
        self.bytes_sender("snapshots", SNAPSHOTS, INITIAL_MESSAGE_BYTES)
    }
    pub fn snapshot_receiver(&self) -> Result<BytesReceiver<S, ()>, IpcError> {
        self.bytes_receiver("snapshots", SNAPSHOTS)
    }
    pub fn step_sender(&self) -> Result<BytesSender<S, ()>, IpcError> {
        self.bytes_sender("steps", STEPS, INITIAL_STEP_BYTES)
    }
    pub fn step_receiver(&self) -> Result<BytesReceiver<S, ()>, IpcError> {
        self.bytes_receiver("steps", STEPS)
    }
    pub fn pose_sender(&self) -> Result<ValueSender<S, PoseMessage>, IpcError> {
        self.value_sender("poses", POSES)
    }
    pub fn pose_receiver(&self) -> Result<ValueReceiver<S, PoseMessage>, IpcError> {
        self.value_receiver("poses", POSES)
    }
    pub fn heartbeat_sender(&self) -> Result<ValueSender<S, Heartbeat>, IpcError> {
        self.value_sender("heartbeats", HEARTBEATS)
    }
    pub fn heartbeat_receiver(&self) -> Result<ValueReceiver<S, Heartbeat>, IpcError> {
        self.value_receiver("heartbeats", HEARTBEATS)
    }
    pub fn abort_sender(&self) -> Result<EventSender<S>, IpcError> {
        Ok(EventSender {
            notifier: self.notifier("abort")?,
        })
    }
    pub fn abort_receiver(&self) -> Result<EventReceiver<S>, IpcError> {
        Ok(EventReceiver {
            listener: self.listener("abort")?,
        })
    }
}

impl<S: Service, H: Debug + ZeroCopySend + Copy + Default + 'static> BytesSender<S, H> {
    /// Sends `bytes` under `header`: one copy, straight into the loaned shared memory.
    pub fn send(&self, header: H, bytes: &[u8]) -> Result<(), IpcError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| IpcError::iceoryx("loaning a sample", e))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(bytes);
        sample.send().map_err(|e| IpcError::iceoryx("sending", e))?;
        self.notifier
            .notify()
            .map_err(|e| IpcError::iceoryx("notifying", e))?;
        Ok(())
    }

    /// Delivers the history to subscribers that joined since the last send.
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
    }
}

impl<S: Service, H: Debug + ZeroCopySend + Copy + Default + 'static> BytesReceiver<S, H> {
    /// Sleeps until a sample may be there or `timeout` passed.
    pub fn wait(&self, timeout: Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
    }

    pub fn receive(&self) -> Result<Option<Sample<S, [u8], H>>, IpcError> {
        self.subscriber
            .receive()
            .map_err(|e| IpcError::iceoryx("receiving", e))
    }

    /// The newest sample, dropping older ones.
    pub fn receive_latest(&self) -> Result<Option<Sample<S, [u8], H>>, IpcError> {
        let mut latest = None;
        while let Some(s) = self.receive()? {
            latest = Some(s);
        }
        Ok(latest)
    }
}

impl<S: Service, T: Debug + ZeroCopySend + Copy + 'static> ValueSender<S, T> {
    pub fn send(&self, value: T) -> Result<(), IpcError> {
        self.publisher
            .send_copy(value)
            .map_err(|e| IpcError::iceoryx("sending", e))?;
        self.notifier
            .notify()
            .map_err(|e| IpcError::iceoryx("notifying", e))?;
        Ok(())
    }
}

impl<S: Service, T: Debug + ZeroCopySend + Copy + 'static> ValueReceiver<S, T> {
    pub fn wait(&self, timeout: Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
    }

    pub fn receive(&self) -> Result<Option<T>, IpcError> {
        Ok(self
            .subscriber
            .receive()
            .map_err(|e| IpcError::iceoryx("receiving", e))?
            .map(|s| *s.payload()))
    }
}

impl<S: Service> EventSender<S> {
    pub fn notify(&self) -> Result<(), IpcError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| IpcError::iceoryx("notifying", e))
    }
}

impl<S: Service> EventReceiver<S> {
    /// Waits up to `timeout`; true when the event came.
    pub fn wait(&self, timeout: Duration) -> bool {
        self.listener
            .timed_wait(|_| {}, timeout)
            .is_ok_and(|n| n > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_records_no_listing_finds_are_removed_and_foreign_ones_kept() {
        if check_shared_memory().is_err() {
            println!("skipping: no usable /dev/shm on this machine");
            return;
        }
        let instance = Instance::new(format!("orphan{}", std::process::id())).unwrap();
        let config = instance.config().unwrap();
        let nodes = PathBuf::from(config.global.node_dir().to_string());
        // What a node killed half-way through its creation leaves: details, no monitor.
        let orphan = nodes.join(format!("{}4242", std::process::id()));
        std::fs::create_dir_all(&orphan).unwrap();
        std::fs::write(
            orphan.join(format!("{}node.details", instance.prefix())),
            b"x",
        )
        .unwrap();
        // A monitoring token without details (its cleanup fails in iceoryx2).
        let token = format!(
            "{}{}4444.node_monitor",
            instance.prefix(),
            std::process::id()
        );
        std::fs::write(nodes.join(&token), b"").unwrap();
        std::fs::write(nodes.join(format!("{token}_context")), b"").unwrap();
        // A directory with another instance's file in it is not this instance's to remove.
        let foreign = nodes.join(format!("{}4343", std::process::id()));
        std::fs::create_dir_all(&foreign).unwrap();
        std::fs::write(foreign.join("iox2_someone_else_node.details"), b"x").unwrap();
        assert_eq!(instance.leftover_files().len(), 3);
        assert_eq!(instance.remove_stale().unwrap(), 2);
        assert!(!orphan.exists());
        assert!(instance.leftover_files().is_empty());
        assert!(foreign.join("iox2_someone_else_node.details").exists());
        std::fs::remove_dir_all(&foreign).unwrap();
    }
}
