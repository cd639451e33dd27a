//! The edgeslam2 viewer (issue 26): map points, keyframe frusta, the estimated trajectory against
//! Sim(3)-aligned ground truth, the current frame, and timelines of tracking latency, bandwidth
//! and events, all scrubbed by one time slider.
//!
//! * [`source`]: the one interface the data comes through ([`ViewerSource`]); a recording
//!   (`viewer FILE.mcap`, [`RecordingSource`]) now, live sources (iceoryx2 from a mobile, zenoh
//!   from an edge) plug in there.
//! * [`app`]: the UI ([`ViewerApp`]), drawn with egui's painter (a simple orbit camera,
//!   [`orbit`], projects the 3-D view; no GPU 3-D pipeline).
//! * [`software`]: a CPU renderer of egui's output, for headless screenshots and for measuring
//!   the frame time without a GPU; the window itself (`eframe`, OpenGL) is `main.rs`'s.

pub mod app;
pub mod model;
pub mod orbit;
pub mod scene;
pub mod software;
pub mod source;

pub use app::ViewerApp;
pub use model::{AgentId, RunData};
pub use software::Headless;
pub use source::{RecordingSource, SourceError, ViewerSource};
