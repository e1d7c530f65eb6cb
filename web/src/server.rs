//! The HTTP + websocket server and the bridge from workstation events to protocol messages.

use crate::protocol::{image_frame, poses_frame, scene_nodes, ClientMsg, Control, JobState, ServerMsg, Stream, MAX_CLIENT_MESSAGE, VERSION};
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;
use wam_core::sim::{Setting, Task};
use wam_core::workstation::{AdaptRequest, Event, Job, Outcome, PreviewRequest, RolloutRequest, VariantChoice, Workstation};

const INDEX: &str = include_str!("../static/index.html");
const APP_JS: &str = include_str!("../static/app.js");
const STYLE: &str = include_str!("../static/style.css");
const THREE: &[u8] = include_bytes!("../node_modules/three/build/three.module.min.js");
const ORBIT: &[u8] = include_bytes!("../node_modules/three/examples/jsm/controls/OrbitControls.js");

/// Errors starting the server.
#[derive(Debug)]
pub enum WebError {
    /// Serving beyond this machine without a token.
    NoToken(IpAddr),
    /// The address could not be bound.
    Bind(SocketAddr, std::io::Error),
    /// The scene could not be built.
    Scene(String),
}

impl std::fmt::Display for WebError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WebError::NoToken(h) => write!(f, "refusing to serve the viewer on {h} without a token: anyone on the network could drive the robot; pass a token (wam generates one with --host)"),
            WebError::Bind(a, e) => write!(f, "cannot listen on {a}: {e} (choose another --port)"),
            WebError::Scene(e) => write!(f, "cannot build the scene: {e}"),
        }
    }
}

/// Where and how to serve.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Address to bind (loopback by default).
    pub host: IpAddr,
    /// Port (0: any free one).
    pub port: u16,
    /// Token every request must carry (`?token=`); required off loopback.
    pub token: Option<String>,
    /// A page that answers nothing (not even the pings sent every third of this) or does not
    /// read what it is sent for this long is disconnected.
    pub idle_timeout: std::time::Duration,
}

/// Pages connected at once at most; one more gets 503.
pub const MAX_PAGES: usize = 32;

impl Default for ServeOptions {
    fn default() -> Self {
        ServeOptions { host: IpAddr::from([127, 0, 0, 1]), port: 0, token: None, idle_timeout: std::time::Duration::from_secs(45) }
    }
}

/// A running viewer; stops when dropped.
pub struct Viewer {
    /// The page's address (with the token, if any).
    pub url: String,
    /// The bound address.
    pub addr: SocketAddr,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
    hub: Arc<Hub>,
}

impl Viewer {
    /// Plays a recorded robot episode (replayed in its scene) to every page at the control
    /// rate: a workstation job ([`Workstation::replay`]), so every front end sees it and a
    /// rollout cannot interleave with it. Refused while the workstation runs a job.
    pub fn play_episode(&self, r: wam_core::data::replay::Replayed) -> Result<(), String> {
        self.hub.ws.replay(r).map(|_| ()).map_err(|e| e.to_string())
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        if let Some(s) = self.shutdown.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[derive(Clone, Debug)]
enum Out {
    Text(Arc<str>),
    Binary(Arc<[u8]>),
}

impl Out {
    fn msg(m: &ServerMsg) -> Out {
        Out::Text(serde_json::to_string(m).unwrap_or_default().into())
    }
    fn message(&self) -> Message {
        match self {
            Out::Text(s) => Message::Text(s.to_string().into()),
            Out::Binary(b) => Message::Binary(b.to_vec().into()),
        }
    }
}

/// What a page that joins now needs to catch up.
#[derive(Default)]
struct Replay {
    scene: Vec<Out>,
    poses: Option<Out>,
    camera: Option<Out>,
    demo: Vec<Out>,
    preview: Vec<Out>,
    checklist: Option<ServerMsg>,
    adapt: Vec<Out>,
    score: Option<Out>,
    memory: Option<Out>,
    job: Option<Out>,
}

impl Replay {
    fn all(&self) -> Vec<Out> {
        let mut v = self.scene.clone();
        v.extend(self.poses.clone());
        v.extend(self.camera.clone());
        if !self.demo.is_empty() {
            v.push(Out::msg(&ServerMsg::StreamReset { stream: Stream::Demo as u8 }));
            v.extend(self.demo.iter().cloned());
        }
        if !self.preview.is_empty() {
            v.push(Out::msg(&ServerMsg::StreamReset { stream: Stream::Preview as u8 }));
            v.extend(self.preview.iter().cloned());
        }
        v.extend(self.checklist.as_ref().map(Out::msg));
        v.extend(self.adapt.iter().cloned());
        v.extend(self.score.clone());
        v.extend(self.memory.clone());
        v.extend(self.job.clone());
        v
    }
}

struct Hub {
    ws: Arc<Workstation>,
    tx: broadcast::Sender<Out>,
    replay: Mutex<Replay>,
    token: Option<String>,
    hello: Out,
    /// Pages connected now (at most [`MAX_PAGES`]).
    pages: std::sync::atomic::AtomicUsize,
    idle_timeout: std::time::Duration,
}

/// One page's place among the [`MAX_PAGES`]; freed when dropped (the page left, or its upgrade
/// failed).
struct PageSlot(Arc<Hub>);

impl PageSlot {
    fn take(hub: &Arc<Hub>) -> Option<PageSlot> {
        use std::sync::atomic::Ordering;
        hub.pages.fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| (n < MAX_PAGES).then_some(n + 1)).ok().map(|_| PageSlot(hub.clone()))
    }
}

impl Drop for PageSlot {
    fn drop(&mut self) {
        self.0.pages.fetch_sub(1, std::sync::atomic::Ordering::AcqRel);
    }
}

impl Hub {
    fn replay(&self) -> std::sync::MutexGuard<'_, Replay> {
        self.replay.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn send(&self, o: Out) {
        let _ = self.tx.send(o);
    }

    /// A new scene for every page (its poses follow as `SimState` events).
    fn set_scene(&self, d: &wam_core::sim::describe::SceneDescription) {
        let mut scene = vec![Out::msg(&ServerMsg::SceneReset { name: d.name.clone(), camera_pos: d.camera.pos })];
        scene.extend(scene_nodes(d).into_iter().map(|node| Out::msg(&ServerMsg::SceneAdd { node })));
        let mut r = self.replay();
        r.scene = scene.clone();
        r.poses = None;
        r.camera = None;
        drop(r);
        for o in scene {
            self.send(o);
        }
    }

    /// Turns one workstation event into messages.
    fn on_event(&self, e: Event) {
        match e {
            // Showing a scene is a job so that it cannot interleave with a rollout, but its
            // start and end would only be noise on the page: only a failure is news.
            Event::Started { job: Job::Scene, .. } => {}
            Event::Finished { job: Job::Scene, outcome: Outcome::Done | Outcome::Cancelled, .. } => {}
            Event::Started { job, .. } => {
                let o = Out::msg(&ServerMsg::Job { job, state: JobState::Started, error: None });
                let mut r = self.replay();
                r.job = Some(o.clone());
                match job {
                    Job::Adapt => r.adapt.clear(),
                    Job::Preview => r.preview.clear(),
                    Job::Rollout | Job::Replay => {
                        r.score = None;
                        r.checklist = None;
                    }
                    Job::Record | Job::Load | Job::Scene | Job::SaveVideo => {}
                }
                drop(r);
                if job == Job::Preview {
                    self.send(Out::msg(&ServerMsg::StreamReset { stream: Stream::Preview as u8 }));
                }
                self.send(o);
            }
            Event::Finished { job, outcome, .. } => {
                let (state, error) = match outcome {
                    Outcome::Done => (JobState::Done, None),
                    Outcome::Cancelled => (JobState::Cancelled, None),
                    Outcome::Failed(e) => (JobState::Failed, Some(e)),
                };
                let o = Out::msg(&ServerMsg::Job { job, state, error });
                self.replay().job = Some(o.clone());
                self.send(o);
            }
            Event::AdaptEncoding { .. } | Event::Decoding { .. } => {}
            Event::AdaptProgress { step, steps, loss_vg, loss_kvm, total, .. } => {
                let o = Out::msg(&ServerMsg::AdaptProgress { step, steps, loss_vg, loss_kvm, total });
                self.replay().adapt.push(o.clone());
                self.send(o);
            }
            Event::AdaptDone { .. } => {}
            Event::PreviewFrame { index, frame } => {
                let o = Out::Binary(image_frame(Stream::Preview, index, &frame).into());
                self.replay().preview.push(o.clone());
                self.send(o);
            }
            Event::Scene { description, checklist, .. } => {
                self.set_scene(&description);
                let m = ServerMsg::Checklist { milestones: checklist };
                self.replay().checklist = Some(m.clone());
                self.send(Out::msg(&m));
            }
            Event::SimState { poses, progress, .. } => {
                let o = Out::Binary(poses_frame(&poses, progress).into());
                self.replay().poses = Some(o.clone());
                self.send(o);
            }
            Event::CameraFrame { step, frame } => {
                let o = Out::Binary(image_frame(Stream::Camera, step, &frame).into());
                self.replay().camera = Some(o.clone());
                self.send(o);
            }
            Event::Milestone { step, name, progress } => {
                if let Some(ServerMsg::Checklist { milestones }) = self.replay().checklist.as_mut() {
                    if let Some(m) = milestones.iter_mut().find(|m| m.name == name) {
                        m.reached_at = Some(step);
                    }
                }
                self.send(Out::msg(&ServerMsg::Milestone { step, name, progress }));
            }
            Event::RolloutScore { score, steps, .. } => {
                let o = Out::msg(&ServerMsg::Score { progress: score.progress, steps });
                let mut r = self.replay();
                r.checklist = Some(ServerMsg::Checklist { milestones: score.milestones });
                r.score = Some(o.clone());
                drop(r);
                self.send(o);
            }
            Event::DemosChanged => {
                // The page shows the most recently loaded demo.
                let frames = self.ws.with_session(|s| s.demos.last().map(|d| d.frames())).unwrap_or_default();
                let outs: Vec<Out> = frames.iter().enumerate().map(|(i, f)| Out::Binary(image_frame(Stream::Demo, i, f).into())).collect();
                self.replay().demo = outs.clone();
                self.send(Out::msg(&ServerMsg::StreamReset { stream: Stream::Demo as u8 }));
                for o in outs {
                    self.send(o);
                }
            }
            Event::MemoryChanged => {
                let name = self.ws.with_session(|s| s.memory.as_ref().map(|m| if m.meta.name.is_empty() { "unsaved".to_string() } else { m.meta.name.clone() }));
                let o = Out::msg(&ServerMsg::Memory { name });
                self.replay().memory = Some(o.clone());
                self.send(o);
            }
            Event::LibraryChanged => {}
        }
    }

    /// Carries out a page's command; an error is for that page only.
    fn execute(&self, msg: ClientMsg) -> Result<(), String> {
        let task = |t: &str| t.parse::<Task>().map_err(|e| e.to_string());
        let setting = |s: &str| s.parse::<Setting>().map_err(|e| e.to_string());
        match msg {
            ClientMsg::Rollout { task: t, variant, setting: s, seed, max_steps } => {
                let t = task(&t)?;
                let v = if variant == "as-shown" { VariantChoice::AsShown } else { VariantChoice::Index(t.variant(&variant).map_err(|e| e.to_string())?) };
                if max_steps == 0 || max_steps > 2000 {
                    return Err(format!("max_steps must be 1 to 2000, not {max_steps}"));
                }
                let req = RolloutRequest { variant: v, max_steps, ..RolloutRequest::new(t, setting(&s)?, seed) };
                self.ws.rollout(req).map(|_| ()).map_err(|e| e.to_string())
            }
            ClientMsg::Preview { task: t, setting: s, seed } => {
                let req = PreviewRequest { task: task(&t)?, setting: setting(&s)?, seed, chunks: 6, use_memory: true };
                self.ws.preview(req).map(|_| ()).map_err(|e| e.to_string())
            }
            ClientMsg::Adapt { task: t } => {
                // The inner loop the model was meta-trained with.
                let mut req = AdaptRequest::new(task(&t)?);
                req.cfg = self.ws.adapt_config();
                self.ws.adapt(req).map(|_| ()).map_err(|e| e.to_string())
            }
            ClientMsg::Stop {} => {
                self.ws.cancel();
                Ok(())
            }
            ClientMsg::ApplyMemory { name } => self.ws.apply_memory(&name).map(|_| ()).map_err(|e| e.to_string()),
            ClientMsg::ShowScene { task: t, setting: s, seed } => self.ws.show_scene(task(&t)?, setting(&s)?, seed).map(|_| ()).map_err(|e| e.to_string()),
        }
    }
}

/// A page's message, parsed.
fn parse(text: &str) -> Result<ClientMsg, String> {
    serde_json::from_str(text).map_err(|e| format!("malformed message ({e}); see web/PROTOCOL.md"))
}

/// Commands a page may send per second, sustained (`show_scene` aside: it is coalesced).
pub const COMMANDS_PER_SECOND: f64 = 20.0;
/// Commands a page may send in a burst.
const COMMAND_BURST: f64 = 40.0;
/// `show_scene` builds at most one scene per page this often; the latest request wins.
const SCENE_EVERY: std::time::Duration = std::time::Duration::from_millis(100);

/// A token bucket: `take` is false when the page is over its rate.
struct Bucket {
    tokens: f64,
    at: tokio::time::Instant,
}

impl Bucket {
    fn new() -> Bucket {
        Bucket { tokens: COMMAND_BURST, at: tokio::time::Instant::now() }
    }
    fn take(&mut self) -> bool {
        let now = tokio::time::Instant::now();
        self.tokens = (self.tokens + (now - self.at).as_secs_f64() * COMMANDS_PER_SECOND).min(COMMAND_BURST);
        self.at = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

fn controls() -> Vec<Control> {
    let tasks: serde_json::Map<String, serde_json::Value> = Task::ALL.iter().map(|t| (t.name().to_string(), serde_json::json!(t.variants()))).collect();
    let c = |id: &str, kind: &str, label: &str, options: Vec<String>, value: serde_json::Value| Control { id: id.into(), kind: kind.into(), label: label.into(), options, value };
    vec![
        c("task", "dropdown", "Task", Task::ALL.iter().map(|t| t.name().to_string()).collect(), "deliver-drink".into()),
        c("variants", "data", "Variants per task", vec![], serde_json::Value::Object(tasks)),
        c("variant", "dropdown", "Variant", vec![], "as-shown".into()),
        c("setting", "dropdown", "Setting", vec!["new".into(), "orig".into()], "new".into()),
        c("seed", "number", "Scene seed", vec![], 0.into()),
        c("rollout", "button", "Roll out", vec![], serde_json::Value::Null),
        c("preview", "button", "Preview", vec![], serde_json::Value::Null),
        c("adapt", "button", "Adapt on loaded demos", vec![], serde_json::Value::Null),
        c("stop", "button", "Stop", vec![], serde_json::Value::Null),
        c("progress", "progress", "Rubric progress", vec![], 0.0.into()),
        c("losses", "plot", "TTT losses", vec![], serde_json::Value::Null),
        c("checklist", "checklist", "Rubric", vec![], serde_json::Value::Null),
    ]
}

/// Starts the viewer for a workstation. Binds at once (so a busy port is an error here), then
/// serves on its own thread.
pub fn serve(ws: Arc<Workstation>, opts: ServeOptions) -> Result<Viewer, WebError> {
    if !opts.host.is_loopback() && opts.token.as_deref().is_none_or(str::is_empty) {
        return Err(WebError::NoToken(opts.host));
    }
    let bind = SocketAddr::new(opts.host, opts.port);
    let listener = std::net::TcpListener::bind(bind).map_err(|e| WebError::Bind(bind, e))?;
    listener.set_nonblocking(true).map_err(|e| WebError::Bind(bind, e))?;
    let addr = listener.local_addr().map_err(|e| WebError::Bind(bind, e))?;
    let (tx, _) = broadcast::channel(8192);
    let hello = Out::msg(&ServerMsg::Hello { version: VERSION, model: ws.model().fingerprint.clone(), controls: controls() });
    let hub = Arc::new(Hub { ws: ws.clone(), tx, replay: Mutex::new(Replay::default()), token: opts.token.clone(), hello, pages: 0.into(), idle_timeout: opts.idle_timeout });
    let kept = hub.clone();
    // The bridge: workstation events → messages, for as long as the workstation lives.
    let events = ws.subscribe();
    let bridge = Arc::downgrade(&hub);
    std::thread::spawn(move || {
        for e in events.iter() {
            match bridge.upgrade() {
                Some(h) => h.on_event(e),
                None => break,
            }
        }
    });
    // The scene a page sees first, unless a job is running (it shows its own); waited for, so
    // the workstation is idle again when this returns.
    if ws.show_scene(Task::DeliverDrink, Setting::New, 0).is_ok() {
        ws.wait();
        if let Some(e) = ws.session().last_error {
            return Err(WebError::Scene(e));
        }
    }
    let app = Router::new().route("/", get(index)).route("/static/{*path}", get(asset)).route("/ws", get(socket)).with_state(hub.clone());
    drop(hub);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::Builder::new()
        .name("wam-viewer".into())
        .spawn(move || {
            let rt = match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
                Ok(rt) => rt,
                Err(e) => return tracing::error!("viewer runtime: {e}"),
            };
            rt.block_on(async move {
                let Ok(l) = tokio::net::TcpListener::from_std(listener) else { return };
                let _ = axum::serve(l, app)
                    .with_graceful_shutdown(async move {
                        let _ = stop_rx.await;
                    })
                    .await;
            });
        })
        .map_err(|e| WebError::Bind(addr, e))?;
    let host = if opts.host.is_unspecified() { "127.0.0.1".to_string() } else { opts.host.to_string() };
    let url = match &opts.token {
        Some(t) => format!("http://{host}:{}/?token={t}", addr.port()),
        None => format!("http://{host}:{}/", addr.port()),
    };
    Ok(Viewer { url, addr, shutdown: Some(stop_tx), thread: Some(thread), hub: kept })
}

fn authorised(hub: &Hub, q: &HashMap<String, String>) -> bool {
    match &hub.token {
        None => true,
        Some(t) => q.get("token") == Some(t),
    }
}

/// The cookie the page gets with its HTML: the browser sends it with the page's own asset
/// requests (stylesheet, modules), which cannot carry `?token=`.
const TOKEN_COOKIE: &str = "wam_token";

/// Whether a request carries the token, in its query or in the page's cookie.
fn authorised_with_cookie(hub: &Hub, q: &HashMap<String, String>, headers: &HeaderMap) -> bool {
    let Some(t) = &hub.token else { return true };
    authorised(hub, q) || headers.get_all(header::COOKIE).iter().filter_map(|c| c.to_str().ok()).flat_map(|c| c.split(';')).any(|kv| kv.trim().split_once('=') == Some((TOKEN_COOKIE, t.as_str())))
}

async fn index(State(hub): State<Arc<Hub>>, Query(q): Query<HashMap<String, String>>, headers: HeaderMap) -> Response {
    if !host_allowed(&hub, &headers) {
        return wrong_host(&headers);
    }
    if !authorised(&hub, &q) {
        return (StatusCode::UNAUTHORIZED, "this viewer needs the token printed by wam: open the URL it printed").into_response();
    }
    let mut r = ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX).into_response();
    if let Some(cookie) = hub.token.as_ref().and_then(|t| header::HeaderValue::from_str(&format!("{TOKEN_COOKIE}={t}; Path=/static; HttpOnly; SameSite=Strict")).ok()) {
        r.headers_mut().insert(header::SET_COOKIE, cookie);
    }
    r
}

async fn asset(State(hub): State<Arc<Hub>>, axum::extract::Path(path): axum::extract::Path<String>, Query(q): Query<HashMap<String, String>>, headers: HeaderMap) -> Response {
    if !host_allowed(&hub, &headers) {
        return wrong_host(&headers);
    }
    // Every request carries the token when there is one, the page's assets too (in the cookie
    // the page was served with).
    if !authorised_with_cookie(&hub, &q, &headers) {
        return (StatusCode::UNAUTHORIZED, "this viewer needs the token printed by wam: open the URL it printed").into_response();
    }
    let (body, kind): (&[u8], &str) = match path.as_str() {
        "app.js" => (APP_JS.as_bytes(), "text/javascript"),
        "style.css" => (STYLE.as_bytes(), "text/css"),
        "three.module.js" => (THREE, "text/javascript"),
        "addons/OrbitControls.js" => (ORBIT, "text/javascript"),
        _ => return (StatusCode::NOT_FOUND, "no such file").into_response(),
    };
    ([(header::CONTENT_TYPE, kind)], body).into_response()
}

/// DNS-rebinding check: a server without a token (loopback only) answers only requests that
/// name a loopback host. A page on attacker.example whose name was rebound to 127.0.0.1 sends
/// `Host: attacker.example:PORT` (and a matching Origin, so the same-origin check alone passes
/// it). With a token the token is the check: a rebinding page cannot know it.
fn host_allowed(hub: &Hub, headers: &HeaderMap) -> bool {
    if hub.token.is_some() {
        return true;
    }
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("");
    // Strip the port: "[::1]:8080" → "[::1]", "localhost:8080" → "localhost".
    let name = match host.rsplit_once(':') {
        Some((n, port)) if port.chars().all(|c| c.is_ascii_digit()) && !n.is_empty() => n,
        _ => host,
    };
    matches!(name.to_ascii_lowercase().as_str(), "127.0.0.1" | "localhost" | "[::1]")
}

fn wrong_host(headers: &HeaderMap) -> Response {
    tracing::warn!("refused a request for host {:?}", headers.get(header::HOST));
    (StatusCode::FORBIDDEN, "this viewer answers only to 127.0.0.1, localhost or [::1] (serve with --host and a token to reach it by another name)").into_response()
}

/// Same-origin check: a page from another site may not drive this workstation.
fn same_origin(headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN).and_then(|o| o.to_str().ok()) else {
        return true; // not a browser: nothing to forge
    };
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("");
    origin.strip_prefix("http://").or_else(|| origin.strip_prefix("https://")) == Some(host)
}

async fn socket(State(hub): State<Arc<Hub>>, Query(q): Query<HashMap<String, String>>, headers: HeaderMap, up: WebSocketUpgrade) -> Response {
    if !host_allowed(&hub, &headers) {
        return wrong_host(&headers);
    }
    if !authorised(&hub, &q) {
        return (StatusCode::UNAUTHORIZED, "missing or wrong token").into_response();
    }
    if !same_origin(&headers) {
        tracing::warn!("refused a websocket from origin {:?}", headers.get(header::ORIGIN));
        return (StatusCode::FORBIDDEN, "cross-origin websocket refused").into_response();
    }
    // The transport reads up to 4× the protocol's limit, so that a message over the limit can be
    // answered with a close frame (1009, message too big) rather than a dropped connection.
    let Some(slot) = PageSlot::take(&hub) else {
        tracing::warn!("refused a websocket: {MAX_PAGES} pages are connected");
        return (StatusCode::SERVICE_UNAVAILABLE, format!("{MAX_PAGES} viewer pages are open already; close one")).into_response();
    };
    up.max_message_size(4 * MAX_CLIENT_MESSAGE).max_frame_size(4 * MAX_CLIENT_MESSAGE).on_upgrade(move |s| client(s, hub, slot))
}

/// Closes a page's socket with a close frame (code and reason, RFC 6455 §7.4.1), giving up after
/// a second if the page does not read it.
async fn close_with(socket: &mut WebSocket, code: u16, reason: String) {
    let frame = axum::extract::ws::CloseFrame { code, reason: reason.into() };
    let _ = tokio::time::timeout(std::time::Duration::from_secs(1), socket.send(Message::Close(Some(frame)))).await;
}

/// 1001 (going away): the page answered nothing for the idle timeout.
async fn close_idle(socket: &mut WebSocket, idle: std::time::Duration) {
    close_with(socket, axum::extract::ws::close_code::AWAY, format!("no answer from the page for {} s", idle.as_secs_f64())).await;
}

/// 1009 (message too big).
async fn close_too_big(socket: &mut WebSocket) {
    close_with(socket, axum::extract::ws::close_code::SIZE, format!("messages from pages are limited to {MAX_CLIENT_MESSAGE} bytes")).await;
}

/// Sends one message to a page; false when the page is gone or has not read for `idle` (a page
/// that does not read stops sends completing once the TCP window is full).
async fn send_within(socket: &mut WebSocket, m: Message, idle: std::time::Duration) -> bool {
    match tokio::time::timeout(idle, socket.send(m)).await {
        Ok(r) => r.is_ok(),
        Err(_) => {
            tracing::warn!("closing a page's websocket: it has not read for {} s", idle.as_secs_f64());
            false
        }
    }
}

async fn client(mut socket: WebSocket, hub: Arc<Hub>, _slot: PageSlot) {
    let idle = hub.idle_timeout;
    // Subscribe before the snapshot: a message in between arrives twice, never not at all.
    let mut rx = hub.tx.subscribe();
    let catch_up = hub.replay().all();
    for o in std::iter::once(hub.hello.clone()).chain(catch_up) {
        if !send_within(&mut socket, o.message(), idle).await {
            return;
        }
    }
    // Anything from the page (a pong included) counts as an answer; pings go out every third
    // of the idle timeout, so a live page always answers in time.
    let mut heard = tokio::time::Instant::now();
    let mut ping = tokio::time::interval(idle / 3);
    ping.tick().await;
    let mut bucket = Bucket::new();
    // Commands dropped over the rate since the page was last told (told at most once a second).
    let (mut dropped, mut told) = (0usize, tokio::time::Instant::now() - std::time::Duration::from_secs(1));
    // The latest show_scene not yet built, and when the last one was.
    let mut pending_scene: Option<ClientMsg> = None;
    let mut scene_at = tokio::time::Instant::now() - SCENE_EVERY;
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(scene_at + SCENE_EVERY), if pending_scene.is_some() => {
                scene_at = tokio::time::Instant::now();
                if let Some(m) = pending_scene.take() {
                    if let Err(e) = hub.execute(m) {
                        let m = Out::msg(&ServerMsg::Error { message: e });
                        if !send_within(&mut socket, m.message(), idle).await { break }
                    }
                }
            }
            _ = ping.tick() => {
                if heard.elapsed() >= idle {
                    tracing::warn!("closing a page's websocket: no answer for {} s", idle.as_secs_f64());
                    close_idle(&mut socket, idle).await;
                    break;
                }
                if !send_within(&mut socket, Message::Ping(Vec::new().into()), idle).await { break }
            }
            out = rx.recv() => match out {
                Ok(o) => if !send_within(&mut socket, o.message(), idle).await { break },
                Err(broadcast::error::RecvError::Lagged(n)) => tracing::warn!("a slow page skipped {n} messages"),
                Err(broadcast::error::RecvError::Closed) => break,
            },
            msg = socket.recv() => {
                heard = tokio::time::Instant::now();
                match msg {
                    Some(Ok(Message::Text(t))) if t.len() > MAX_CLIENT_MESSAGE => {
                        tracing::warn!("closing a page's websocket: a {} byte message", t.len());
                        close_too_big(&mut socket).await;
                        break;
                    }
                    Some(Ok(Message::Text(t))) => {
                        let result = match parse(t.as_str()) {
                            // Coalesced: a burst of scene requests builds the latest one only.
                            Ok(m @ ClientMsg::ShowScene { .. }) => {
                                pending_scene = Some(m);
                                Ok(())
                            }
                            // Commands and malformed messages alike count against the rate
                            // (so do their replies and warnings).
                            r if bucket.take() => r.and_then(|m| hub.execute(m)),
                            _ => {
                                dropped += 1;
                                if told.elapsed() < std::time::Duration::from_secs(1) {
                                    continue;
                                }
                                told = tokio::time::Instant::now();
                                let n = std::mem::take(&mut dropped);
                                Err(format!("too many messages: at most {COMMANDS_PER_SECOND} a second from a page; {n} dropped"))
                            }
                        };
                        if let Err(e) = result {
                            tracing::warn!("page command refused: {e}");
                            let m = Out::msg(&ServerMsg::Error { message: e });
                            if !send_within(&mut socket, m.message(), idle).await { break }
                        }
                    }
                    Some(Ok(Message::Binary(_))) => {
                        let m = Out::msg(&ServerMsg::Error { message: "binary messages are not accepted from pages".into() });
                        if !send_within(&mut socket, m.message(), idle).await { break }
                    }
                    Some(Ok(Message::Close(_))) | None => break,
                    Some(Ok(_)) => {}
                    Some(Err(e)) => {
                        tracing::warn!("closing a page's websocket: {e}");
                        // Over even the transport's limit: still say why, if the socket can.
                        close_too_big(&mut socket).await;
                        break;
                    }
                }
            },
        }
    }
}

impl std::error::Error for WebError {}
