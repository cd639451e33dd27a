//! The viewer's UI: a time slider that scrubs everything, the 3-D view (map points, keyframe
//! frusta, estimated trajectory and ground truth), the current frame, and timelines (tracking
//! latency with p50/p95/p99, bandwidth up/down, sync/loop events).

use egui::{
    Align2, Color32, CornerRadius, FontId, Mesh, Pos2, Rect, Sense, Shape, Stroke, TextureHandle,
    Ui, Vec2,
};
use nalgebra::{UnitQuaternion, Vector3};

use crate::model::{AgentId, RunData};
use crate::orbit::{Orbit, Projector};
use crate::scene::{DisplayPose, Scene, SceneAgent, prepare};
use crate::source::ViewerSource;

/// The 3-D view's background.
pub const VIEW_BACKGROUND: Color32 = Color32::from_rgb(16, 18, 24);
/// Ground truth, whatever the agent.
pub const GROUND_TRUTH: Color32 = Color32::from_rgb(80, 200, 110);
/// The current camera.
pub const CURRENT_CAMERA: Color32 = Color32::from_rgb(255, 255, 255);
const P50: Color32 = Color32::from_rgb(120, 220, 120);
const P95: Color32 = Color32::from_rgb(240, 200, 60);
const P99: Color32 = Color32::from_rgb(240, 80, 70);

/// The colours of one agent: trajectory, keyframe frusta, map points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgentColours {
    pub trajectory: Color32,
    pub keyframes: Color32,
    pub points: Color32,
}

const PALETTE: [AgentColours; 4] = [
    AgentColours {
        trajectory: Color32::from_rgb(255, 140, 30),
        keyframes: Color32::from_rgb(90, 150, 255),
        points: Color32::from_rgb(185, 190, 205),
    },
    AgentColours {
        trajectory: Color32::from_rgb(230, 60, 200),
        keyframes: Color32::from_rgb(200, 130, 255),
        points: Color32::from_rgb(230, 170, 215),
    },
    AgentColours {
        trajectory: Color32::from_rgb(40, 210, 230),
        keyframes: Color32::from_rgb(110, 240, 200),
        points: Color32::from_rgb(150, 215, 225),
    },
    AgentColours {
        trajectory: Color32::from_rgb(240, 230, 50),
        keyframes: Color32::from_rgb(250, 180, 90),
        points: Color32::from_rgb(225, 220, 160),
    },
];

/// The colours of an agent (cycling through four).
pub fn agent_colours(agent: AgentId) -> AgentColours {
    PALETTE[agent.0 as usize % PALETTE.len()]
}

/// What the 3-D view draws (checkboxes in the side panel).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layers {
    pub points: bool,
    pub keyframes: bool,
    pub trajectory: bool,
    pub ground_truth: bool,
}

impl Default for Layers {
    fn default() -> Self {
        Self {
            points: true,
            keyframes: true,
            trajectory: true,
            ground_truth: true,
        }
    }
}

/// The viewer: a source, the scene made of it, and the view's state.
pub struct ViewerApp {
    source: Box<dyn ViewerSource>,
    scene: Scene,
    time_s: f64,
    playing: bool,
    /// Follow the newest data (a live source, until the user scrubs).
    following: bool,
    orbit: Orbit,
    pub layers: Layers,
    image: Option<(usize, TextureHandle)>,
    image_error: Option<String>,
    view_rect: Option<Rect>,
}

impl ViewerApp {
    pub fn new(source: Box<dyn ViewerSource>) -> Self {
        let scene = prepare(source.data());
        let orbit = Orbit::fit(scene.center, scene.radius, scene.up);
        let (start, end) = source.data().time_range();
        let live = source.is_live();
        Self {
            source,
            scene,
            // A recording opens at its end (the whole map); a live source follows.
            time_s: if live { start } else { end },
            playing: false,
            following: live,
            orbit,
            layers: Layers::default(),
            image: None,
            image_error: None,
            view_rect: None,
        }
    }

    pub fn data(&self) -> &RunData {
        self.source.data()
    }

    pub fn time(&self) -> f64 {
        self.time_s
    }

    pub fn set_time(&mut self, t: f64) {
        let (start, end) = self.data().time_range();
        self.time_s = t.clamp(start, end.max(start));
        self.following = false;
    }

    pub fn orbit_mut(&mut self) -> &mut Orbit {
        &mut self.orbit
    }

    /// Where the 3-D view was drawn in the last frame (screen points).
    pub fn view_rect(&self) -> Option<Rect> {
        self.view_rect
    }

    /// One frame of the whole UI.
    pub fn ui(&mut self, ui: &mut Ui) {
        if self.source.poll() {
            self.scene = prepare(self.source.data());
            if self.following {
                self.time_s = self.source.data().time_range().1;
            }
        }
        let dt = ui.input(|i| f64::from(i.stable_dt));
        if self.playing {
            let (_, end) = self.data().time_range();
            self.time_s = (self.time_s + dt.min(0.1)).min(end);
            if self.time_s >= end {
                self.playing = false;
            }
            ui.ctx().request_repaint();
        }
        egui::Panel::top("viewer_top").show(ui, |ui| self.top_bar(ui));
        egui::Panel::right("viewer_side")
            .default_size(330.0)
            .resizable(false)
            .show(ui, |ui| self.side_panel(ui));
        egui::Panel::bottom("viewer_timelines")
            .exact_size(190.0)
            .show(ui, |ui| self.timelines(ui));
        egui::CentralPanel::no_frame().show(ui, |ui| self.view_3d(ui));
    }

    fn top_bar(&mut self, ui: &mut Ui) {
        ui.horizontal(|ui| {
            ui.strong("edgeslam2 viewer");
            ui.label(&self.source.data().title);
            ui.weak(self.source.describe());
        });
        let (start, end) = self.data().time_range();
        ui.horizontal(|ui| {
            let label = if self.playing { "pause" } else { "play" };
            if ui.button(label).clicked() {
                if !self.playing && self.time_s >= end {
                    self.time_s = start;
                }
                self.playing = !self.playing;
                self.following = false;
            }
            ui.spacing_mut().slider_width = (ui.available_width() - 160.0).max(100.0);
            let mut t = self.time_s;
            let slider = egui::Slider::new(&mut t, start..=end.max(start))
                .suffix(" s")
                .fixed_decimals(2)
                .text("time");
            if ui.add(slider).changed() {
                self.set_time(t);
            }
        });
        let warnings: Vec<String> = self
            .data()
            .warnings
            .iter()
            .chain(&self.scene.notes)
            .cloned()
            .collect();
        for warning in warnings {
            ui.colored_label(
                Color32::from_rgb(255, 190, 60),
                format!("warning: {warning}"),
            );
        }
    }

    fn side_panel(&mut self, ui: &mut Ui) {
        ui.heading("current frame");
        self.current_image(ui);
        ui.separator();
        let t = self.time_s;
        let agents: Vec<SceneAgent> = self.scene.agents.clone();
        for agent in &agents {
            let colours = agent_colours(agent.agent);
            ui.horizontal(|ui| {
                ui.colored_label(colours.trajectory, format!("agent {}", agent.agent.0));
                ui.colored_label(colours.keyframes, "keyframes");
                ui.colored_label(colours.points, "points");
            });
            let run = self.data().agents.iter().find(|a| a.agent == agent.agent);
            if let Some((_, state, tracked)) = run.and_then(|r| latest(&r.states, t, |s| s.0)) {
                ui.label(format!("state {state}, {tracked} tracked points"));
            }
            let keyframes = keyframes_at(agent, t).len();
            ui.label(format!(
                "{keyframes} keyframes, {} map points{}",
                agent.points.len(),
                if agent.points.is_empty() {
                    ""
                } else {
                    " (final map)"
                }
            ));
            match agent.ate_rmse {
                Some(rmse) => ui.label(format!(
                    "Sim(3)-aligned to ground truth: ATE RMSE {rmse:.3} m, scale {:.3}",
                    agent.scale
                )),
                None => ui.label("not aligned (no ground truth)"),
            };
        }
        ui.separator();
        ui.label("show");
        ui.horizontal_wrapped(|ui| {
            ui.checkbox(&mut self.layers.points, "map points");
            ui.checkbox(&mut self.layers.keyframes, "keyframes");
            ui.checkbox(&mut self.layers.trajectory, "trajectory");
            ui.checkbox(&mut self.layers.ground_truth, "ground truth");
        });
        ui.horizontal(|ui| {
            ui.colored_label(GROUND_TRUTH, "ground truth");
            ui.colored_label(CURRENT_CAMERA, "current camera");
        });
        ui.small("drag: turn · right-drag: pan · scroll: zoom · double-click: reset");
    }

    fn current_image(&mut self, ui: &mut Ui) {
        let t = self.time_s;
        let Some(agent) = self.scene.agents.first().map(|a| a.agent) else {
            ui.label("no agent");
            return;
        };
        let Some(frame) = self.source.data().frame_at(agent, t) else {
            ui.label("no image recorded at this time");
            return;
        };
        let index = frame.index;
        if self.image.as_ref().map(|(i, _)| *i) != Some(index) {
            match image::load_from_memory_with_format(&frame.png, image::ImageFormat::Png) {
                Ok(decoded) => {
                    let rgba = decoded.into_rgba8();
                    let size = [rgba.width() as usize, rgba.height() as usize];
                    let colour = egui::ColorImage::from_rgba_unmultiplied(size, rgba.as_raw());
                    let handle = ui.ctx().load_texture(
                        "current-frame",
                        colour,
                        egui::TextureOptions::LINEAR,
                    );
                    self.image = Some((index, handle));
                    self.image_error = None;
                }
                Err(e) => {
                    self.image = None;
                    self.image_error = Some(format!("frame {index}: image unreadable ({e})"));
                }
            }
        }
        if let Some(error) = &self.image_error {
            ui.colored_label(Color32::from_rgb(255, 120, 80), error);
            return;
        }
        if let Some((index, handle)) = &self.image {
            let size = handle.size_vec2();
            let width = ui.available_width().min(size.x);
            let shown = Vec2::new(width, width * size.y / size.x.max(1.0));
            ui.image((handle.id(), shown));
            ui.label(format!("frame {index}"));
        }
    }

    fn view_3d(&mut self, ui: &mut Ui) {
        let (rect, response) = ui.allocate_exact_size(ui.available_size(), Sense::click_and_drag());
        self.view_rect = Some(rect);
        if response.dragged_by(egui::PointerButton::Primary) {
            self.orbit.rotate(response.drag_delta());
        }
        if response.dragged_by(egui::PointerButton::Secondary)
            || response.dragged_by(egui::PointerButton::Middle)
        {
            self.orbit.pan(response.drag_delta(), rect);
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.orbit.zoom(scroll);
            }
        }
        if response.double_clicked() {
            self.orbit = Orbit::fit(self.scene.center, self.scene.radius, self.scene.up);
        }
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, CornerRadius::ZERO, VIEW_BACKGROUND);
        let projector = self.orbit.projector(rect);
        let t = self.time_s;
        let frustum = self.scene.radius * 0.03;
        let camera = self.data().camera;
        let aspect = camera.map_or((0.5, 0.375), |c| {
            (
                f64::from(c.width) / 2.0 / c.fx,
                f64::from(c.height) / 2.0 / c.fy,
            )
        });
        let mut shapes = Vec::new();
        for agent in &self.scene.agents {
            let colours = agent_colours(agent.agent);
            if self.layers.points {
                shapes.push(points_mesh(&projector, rect, &agent.points, colours.points));
            }
            if self.layers.keyframes {
                for keyframe in keyframes_at(agent, t) {
                    frustum_lines(
                        &mut shapes,
                        &projector,
                        keyframe,
                        frustum,
                        aspect,
                        Stroke::new(1.0, colours.keyframes),
                    );
                }
            }
            let estimate = up_to(&agent.estimate, t);
            if self.layers.trajectory {
                polyline(&mut shapes, &projector, estimate, 3.0, colours.trajectory);
            }
            // Over the estimate, thinner: where the two agree both stay visible.
            if self.layers.ground_truth {
                polyline(
                    &mut shapes,
                    &projector,
                    up_to(&agent.ground_truth, t),
                    1.5,
                    GROUND_TRUTH,
                );
            }
            if let Some(current) = estimate.last() {
                frustum_lines(
                    &mut shapes,
                    &projector,
                    current,
                    frustum * 2.0,
                    aspect,
                    Stroke::new(1.5, CURRENT_CAMERA),
                );
            }
        }
        painter.extend(shapes);
        let (label, colour) = if self.scene.agents.iter().all(|a| a.points.is_empty()) {
            (
                format!("no map points · t = {t:.2} s"),
                Color32::from_rgb(255, 190, 60),
            )
        } else {
            (format!("t = {t:.2} s"), Color32::GRAY)
        };
        painter.text(
            rect.left_bottom() + Vec2::new(8.0, -8.0),
            Align2::LEFT_BOTTOM,
            label,
            FontId::monospace(12.0),
            colour,
        );
    }

    fn timelines(&mut self, ui: &mut Ui) {
        let (start, end) = self.data().time_range();
        let span = (end - start).max(1e-9);
        let width = ui.available_width();
        let full = ui.available_rect_before_wrap();
        let label_width = 120.0;
        let plot_x = full.left() + label_width..=full.right() - 8.0;
        let x_of = |t: f64| -> f32 {
            let (lo, hi) = (*plot_x.start(), *plot_x.end());
            lo + ((t - start) / span) as f32 * (hi - lo)
        };
        let rows = [110.0f32, 30.0, 30.0];
        let mut top = full.top() + 4.0;
        let mut row_rects = Vec::new();
        for h in rows {
            row_rects.push(Rect::from_min_max(
                Pos2::new(*plot_x.start(), top),
                Pos2::new(*plot_x.end(), top + h - 6.0),
            ));
            top += h;
        }
        let response = ui.allocate_rect(
            Rect::from_min_max(full.min, Pos2::new(full.right(), top)),
            Sense::click_and_drag(),
        );
        if (response.clicked() || response.dragged())
            && let Some(p) = response.interact_pointer_pos()
            && p.x >= *plot_x.start()
        {
            let t =
                start + f64::from((p.x - plot_x.start()) / (plot_x.end() - plot_x.start())) * span;
            self.set_time(t);
        }
        let painter = ui.painter();
        let text = ui.visuals().text_color();
        let font = FontId::proportional(12.0);
        let frame = Color32::from_gray(60);

        // Latency, with the p50/p95/p99 of each agent.
        let latency_rect = row_rects[0];
        painter.rect_stroke(
            latency_rect,
            CornerRadius::ZERO,
            Stroke::new(1.0, frame),
            egui::StrokeKind::Inside,
        );
        painter.text(
            Pos2::new(full.left() + 4.0, latency_rect.top()),
            Align2::LEFT_TOP,
            "tracking latency",
            font.clone(),
            text,
        );
        let y_max = self
            .scene
            .agents
            .iter()
            .map(|a| a.latency.p99 * 1.3)
            .filter(|v| v.is_finite())
            .fold(0.0f64, f64::max)
            .max(1.0);
        let y_of = |ms: f64| -> f32 {
            latency_rect.bottom() - (ms.min(y_max) / y_max) as f32 * latency_rect.height()
        };
        painter.text(
            Pos2::new(latency_rect.left() + 4.0, latency_rect.top() + 2.0),
            Align2::LEFT_TOP,
            format!("{y_max:.0} ms"),
            font.clone(),
            text,
        );
        painter.text(
            Pos2::new(latency_rect.left() - 4.0, latency_rect.bottom()),
            Align2::RIGHT_BOTTOM,
            "0",
            font.clone(),
            text,
        );
        let mut any_latency = false;
        for (agent, run) in self.scene.agents.iter().zip(&self.source.data().agents) {
            if run.latency_ms.is_empty() {
                continue;
            }
            any_latency = true;
            let colour = agent_colours(agent.agent).trajectory;
            let line: Vec<Pos2> = run
                .latency_ms
                .iter()
                .filter(|(_, ms)| ms.is_finite())
                .map(|&(t, ms)| Pos2::new(x_of(t), y_of(ms)))
                .collect();
            painter.add(Shape::line(line, Stroke::new(1.0, colour)));
            for (value, name, colour) in [
                (agent.latency.p50, "p50", P50),
                (agent.latency.p95, "p95", P95),
                (agent.latency.p99, "p99", P99),
            ] {
                if !value.is_finite() {
                    continue;
                }
                let y = y_of(value);
                painter.hline(latency_rect.x_range(), y, Stroke::new(1.0, colour));
                painter.text(
                    Pos2::new(latency_rect.right() - 4.0, y),
                    Align2::RIGHT_BOTTOM,
                    format!("{name} {value:.1} ms"),
                    font.clone(),
                    colour,
                );
            }
        }
        if !any_latency {
            painter.text(
                latency_rect.center(),
                Align2::CENTER_CENTER,
                "not recorded",
                font.clone(),
                text,
            );
        }

        // Bandwidth up/down.
        let bandwidth_rect = row_rects[1];
        painter.text(
            Pos2::new(full.left() + 4.0, bandwidth_rect.center().y),
            Align2::LEFT_CENTER,
            "bandwidth up/down",
            font.clone(),
            text,
        );
        painter.rect_stroke(
            bandwidth_rect,
            CornerRadius::ZERO,
            Stroke::new(1.0, frame),
            egui::StrokeKind::Inside,
        );
        match &self.source.data().bandwidth {
            None => {
                painter.text(
                    bandwidth_rect.center(),
                    Align2::CENTER_CENTER,
                    "not recorded",
                    font.clone(),
                    text,
                );
            }
            Some(samples) => {
                let peak = samples
                    .iter()
                    .map(|s| s.up_bytes_per_s.max(s.down_bytes_per_s))
                    .filter(|v| v.is_finite())
                    .fold(0.0f64, f64::max)
                    .max(1.0);
                let y =
                    |v: f64| bandwidth_rect.bottom() - (v / peak) as f32 * bandwidth_rect.height();
                for agent in self.scene.agents.iter().map(|a| a.agent) {
                    let colour = agent_colours(agent).trajectory;
                    let mine = samples.iter().filter(|s| s.agent == agent);
                    let up: Vec<Pos2> = mine
                        .clone()
                        .map(|s| Pos2::new(x_of(s.timestamp_s), y(s.up_bytes_per_s)))
                        .collect();
                    let down: Vec<Pos2> = mine
                        .map(|s| Pos2::new(x_of(s.timestamp_s), y(s.down_bytes_per_s)))
                        .collect();
                    painter.add(Shape::line(up, Stroke::new(1.0, colour)));
                    painter.add(Shape::dashed_line(
                        &down,
                        Stroke::new(1.0, colour),
                        4.0,
                        3.0,
                    ));
                }
                painter.text(
                    bandwidth_rect.right_top() + Vec2::new(-4.0, 2.0),
                    Align2::RIGHT_TOP,
                    format!("peak {:.2} MB/s (up solid, down dashed)", peak / 1e6),
                    font.clone(),
                    text,
                );
            }
        }

        // Events: sync and loop (when recorded), log lines.
        let events_rect = row_rects[2];
        painter.text(
            Pos2::new(full.left() + 4.0, events_rect.center().y),
            Align2::LEFT_CENTER,
            "events",
            font.clone(),
            text,
        );
        painter.rect_stroke(
            events_rect,
            CornerRadius::ZERO,
            Stroke::new(1.0, frame),
            egui::StrokeKind::Inside,
        );
        let data = self.source.data();
        let mut missing = Vec::new();
        for (events, name, colour) in [
            (&data.sync_events, "sync", Color32::from_rgb(90, 170, 255)),
            (&data.loop_events, "loop", Color32::from_rgb(255, 90, 200)),
        ] {
            match events {
                None => missing.push(name),
                Some(events) => {
                    for e in events {
                        let x = x_of(e.timestamp_s);
                        painter.vline(x, events_rect.y_range(), Stroke::new(2.0, colour));
                    }
                }
            }
        }
        for e in &data.logs {
            let x = x_of(e.timestamp_s);
            painter.vline(
                x,
                events_rect.top()..=events_rect.center().y,
                Stroke::new(1.0, Color32::from_gray(170)),
            );
        }
        let legend = if missing.is_empty() {
            format!("{} log lines", data.logs.len())
        } else {
            format!(
                "{}: not recorded · {} log lines (ticks)",
                missing.join(", "),
                data.logs.len()
            )
        };
        painter.text(
            events_rect.right_center() + Vec2::new(-4.0, 0.0),
            Align2::RIGHT_CENTER,
            legend,
            font.clone(),
            text,
        );

        // The time cursor across every timeline.
        let x = x_of(self.time_s);
        painter.vline(
            x,
            row_rects[0].top()..=row_rects[2].bottom(),
            Stroke::new(1.5, Color32::from_rgb(255, 255, 255)),
        );
        let _ = width;
    }
}

#[cfg(feature = "window")]
impl eframe::App for ViewerApp {
    fn ui(&mut self, ui: &mut Ui, _frame: &mut eframe::Frame) {
        ViewerApp::ui(self, ui);
    }
}

/// The poses up to time `t` (the slice is in time order).
fn up_to(poses: &[DisplayPose], t: f64) -> &[DisplayPose] {
    &poses[..poses.partition_point(|p| p.timestamp_s <= t)]
}

/// Keyframes shown at `t`: the final (refined) map's from the end of the run on, else those
/// made so far at their pose when made.
fn keyframes_at(agent: &SceneAgent, t: f64) -> &[DisplayPose] {
    if t >= agent.final_at_s && !agent.final_keyframes.is_empty() {
        &agent.final_keyframes
    } else {
        up_to(&agent.keyframes, t)
    }
}

fn latest<T>(items: &[T], t: f64, time: impl Fn(&T) -> f64) -> Option<&T> {
    let end = items.partition_point(|i| time(i) <= t);
    end.checked_sub(1).map(|i| &items[i])
}

/// All points of one colour as one mesh of small squares (one shape for any number of points).
fn points_mesh(projector: &Projector, rect: Rect, points: &[[f32; 3]], colour: Color32) -> Shape {
    let mut mesh = Mesh::default();
    let half = 1.0;
    for p in points {
        let world = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let Some(s) = projector.project(&world) else {
            continue;
        };
        if !rect.contains(s) {
            continue;
        }
        let square = Rect::from_center_size(s.round(), Vec2::splat(2.0 * half));
        mesh.add_colored_rect(square, colour);
    }
    Shape::mesh(mesh)
}

/// A path through the poses' positions, cut where it passes behind the near plane.
fn polyline(
    shapes: &mut Vec<Shape>,
    projector: &Projector,
    poses: &[DisplayPose],
    width: f32,
    colour: Color32,
) {
    let mut run: Vec<Pos2> = Vec::new();
    let stroke = Stroke::new(width, colour);
    for pose in poses {
        match projector.project(&pose.position) {
            Some(p) => run.push(p),
            None => {
                if run.len() > 1 {
                    shapes.push(Shape::line(std::mem::take(&mut run), stroke));
                }
                run.clear();
            }
        }
    }
    if run.len() > 1 {
        shapes.push(Shape::line(run, stroke));
    }
}

/// A camera's frustum: its centre joined to the four corners of an image plane at `depth`.
fn frustum_lines(
    shapes: &mut Vec<Shape>,
    projector: &Projector,
    pose: &DisplayPose,
    depth: f64,
    (half_width, half_height): (f64, f64),
    stroke: Stroke,
) {
    let rotation: UnitQuaternion<f64> = pose.rotation;
    let corner = |x: f64, y: f64| {
        pose.position + rotation * (Vector3::new(x * half_width, y * half_height, 1.0) * depth)
    };
    let corners = [
        corner(-1.0, -1.0),
        corner(1.0, -1.0),
        corner(1.0, 1.0),
        corner(-1.0, 1.0),
    ];
    for (i, c) in corners.iter().enumerate() {
        for (a, b) in [(&pose.position, c), (c, &corners[(i + 1) % 4])] {
            if let Some(segment) = projector.project_segment(a, b) {
                shapes.push(Shape::line_segment(segment, stroke));
            }
        }
    }
}
