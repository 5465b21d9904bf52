//! `holorig run`'s control endpoint: viewers added, moved and removed while the pipeline runs,
//! over HTTP/1.1 with JSON bodies on a Unix socket (mode 0600) or TCP, served by the bounded
//! server of `holorig-http` on its own thread.
//!
//! Routes: `GET /viewers` (the slots), `POST /viewers {"position_m": [x, y, z]}` (a viewer into
//! the first idle slot: 201 with its slot), `PUT /viewers/K {"position_m": [...]}` (move),
//! `DELETE /viewers/K` (the slot goes idle). Errors are 4xx with a JSON body
//! `{"error": MESSAGE, "field": WHAT}`. With a token, every request must send
//! `Authorization: Bearer TOKEN` (401 otherwise).

use crate::{Context, Result, bail};
use glam::DVec3;
use holorig_config::rig::Endpoint;
use holorig_http::{Handler, Limits, Listener, Request, Response, Server};
use holorig_pipeline::{ViewerError, ViewerSlotInfo, ViewerSlots};
use serde_json::{Value, json};
use std::net::TcpListener;
use std::os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The viewer operations the endpoint drives (the pipeline's [`ViewerSlots`], or a stand-in
/// in tests).
pub trait ViewerControl: Send + Sync {
    /// Every slot.
    fn list(&self) -> Vec<ViewerSlotInfo>;
    /// A viewer at `position_m` (world metres) into the first idle slot; its slot.
    fn add(&self, position_m: DVec3) -> Result<usize, ViewerError>;
    /// Move slot `slot`'s viewer to `position_m` (world metres).
    fn set_position(&self, slot: usize, position_m: DVec3) -> Result<(), ViewerError>;
    /// Make slot `slot` idle.
    fn remove(&self, slot: usize) -> Result<(), ViewerError>;
}

impl ViewerControl for ViewerSlots {
    fn list(&self) -> Vec<ViewerSlotInfo> {
        ViewerSlots::list(self)
    }
    fn add(&self, position_m: DVec3) -> Result<usize, ViewerError> {
        ViewerSlots::add(self, position_m)
    }
    fn set_position(&self, slot: usize, position_m: DVec3) -> Result<(), ViewerError> {
        ViewerSlots::set_position(self, slot, position_m)
    }
    fn remove(&self, slot: usize) -> Result<(), ViewerError> {
        ViewerSlots::remove(self, slot)
    }
}

/// Shortest token accepted on a non-loopback address (as the rig file's check wants).
const MIN_TOKEN_CHARS: usize = 16;

/// The control server: a listener on its own thread, stopped (and its socket file removed)
/// when dropped.
pub struct ControlServer {
    /// Where it listens, the port resolved when 0 was asked for.
    endpoint: Endpoint,
    /// Declared before the socket file: the server stops before its file is removed.
    _server: Server,
    /// The socket file this server made.
    _socket_file: Option<SocketFile>,
}

impl ControlServer {
    /// Listen on `endpoint` and serve `control` within the default [`Limits`]. `token`:
    /// required of every request when given; required (16 characters or more) when
    /// `endpoint` is TCP on a non-loopback address. A Unix socket path with a live server
    /// behind it is refused; a stale socket file (no one listening) is replaced; any other
    /// file there is refused.
    pub fn start(
        endpoint: &Endpoint,
        token: Option<String>,
        control: Box<dyn ViewerControl>,
    ) -> Result<Self> {
        if let Endpoint::Tcp(a) = endpoint
            && !a.ip().is_loopback()
            && token
                .as_ref()
                .is_none_or(|t| t.chars().count() < MIN_TOKEN_CHARS)
        {
            bail!(
                "control endpoint {a} is not a loopback address: a token of {MIN_TOKEN_CHARS} characters or more is required"
            );
        }
        if token.as_ref().is_some_and(|t| t.is_empty()) {
            bail!("the control token is empty");
        }
        let (listener, endpoint, socket_file) = match endpoint {
            Endpoint::Unix(path) => {
                let (l, file) = SocketFile::bind(path, "control socket")?;
                (Listener::Unix(l), Endpoint::Unix(path.clone()), Some(file))
            }
            Endpoint::Tcp(a) => {
                let l = TcpListener::bind(a)
                    .with_context(|| format!("binding the control endpoint {a}"))?;
                let a = l.local_addr()?;
                (Listener::Tcp(l), Endpoint::Tcp(a), None)
            }
        };
        let limits = Limits {
            max_body_bytes: MAX_BODY,
            ..Limits::default()
        };
        let server = Server::start(
            "control-http",
            listener,
            limits,
            Arc::new(Control { token, control }),
        )?;
        Ok(Self {
            endpoint,
            _server: server,
            _socket_file: socket_file,
        })
    }

    /// Where it listens (a TCP port resolved when 0 was asked for).
    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }
}

/// Largest request body read, bytes (a position is a few dozen).
const MAX_BODY: usize = 16 * 1024;

/// A Unix socket file a server bound, removed when dropped if it is still the one bound
/// (another server may have replaced it since). Shared by the control endpoint and the viewer
/// feeds.
pub struct SocketFile {
    path: PathBuf,
    /// (device, inode) of the socket file bound.
    id: (u64, u64),
}

impl SocketFile {
    /// Listen on `path`, the socket file readable and writable by this user only (mode 0600,
    /// whatever the umask): a live server behind it is refused; a stale socket file (no one
    /// listening) is replaced; any other file there is refused. `what` names the socket in
    /// errors ("control socket").
    pub fn bind(path: &Path, what: &str) -> Result<(UnixListener, Self)> {
        clear_stale_socket(path, what)?;
        // Bound under a private name, made 0600, then renamed into place: no client can
        // connect while the umask's mode is on it.
        let mut hidden = path.as_os_str().to_owned();
        hidden.push(format!(".{}.binding", std::process::id()));
        let hidden = PathBuf::from(hidden);
        let _ = std::fs::remove_file(&hidden);
        let l = UnixListener::bind(&hidden)
            .with_context(|| format!("binding the {what} {}", path.display()))?;
        let placed = std::fs::set_permissions(&hidden, std::fs::Permissions::from_mode(0o600))
            .and_then(|()| std::fs::rename(&hidden, path));
        if let Err(e) = placed {
            let _ = std::fs::remove_file(&hidden);
            Err(e).with_context(|| format!("making the {what} {} mode 0600", path.display()))?;
        }
        let m = std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
        let file = Self {
            path: path.to_path_buf(),
            id: (m.dev(), m.ino()),
        };
        Ok((l, file))
    }
}

impl Drop for SocketFile {
    fn drop(&mut self) {
        if std::fs::symlink_metadata(&self.path).is_ok_and(|m| (m.dev(), m.ino()) == self.id) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Make way for a socket at `path`: nothing there, or a socket no one listens on (removed).
fn clear_stale_socket(path: &Path, what: &str) -> Result<()> {
    let Ok(m) = std::fs::symlink_metadata(path) else {
        return Ok(());
    };
    if !m.file_type().is_socket() {
        bail!(
            "{what} {}: a file that is not a socket is in the way",
            path.display()
        );
    }
    if UnixStream::connect(path).is_ok() {
        bail!(
            "{what} {}: another server is listening there",
            path.display()
        );
    }
    std::fs::remove_file(path)
        .with_context(|| format!("removing the stale {what} {}", path.display()))?;
    Ok(())
}

/// Equal without an early exit, so that the time taken tells nothing of where they differ.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = a.len() ^ b.len();
    for i in 0..a.len().max(b.len()) {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= usize::from(x ^ y);
    }
    diff == 0
}

/// A response: status line, JSON body.
struct Reply {
    status: u16,
    body: Value,
}

fn error(status: u16, field: &str, message: impl std::fmt::Display) -> Reply {
    Reply {
        status,
        body: json!({ "error": message.to_string(), "field": field }),
    }
}

fn slot_json(s: &ViewerSlotInfo) -> Value {
    json!({ "slot": s.slot, "active": s.active, "position_m": s.position_m.to_array() })
}

/// A pipeline refusal as a response naming what was wrong.
fn viewer_error(e: ViewerError) -> Reply {
    match e {
        ViewerError::NoSuchSlot { .. } => error(404, "slot", e),
        ViewerError::Idle { .. } => error(409, "slot", e),
        ViewerError::NoFreeSlot { .. } => error(409, "slot", e),
        ViewerError::Position { .. } => error(400, "position_m", e),
    }
}

/// The request body's position: `{"position_m": [x, y, z]}`, finite world metres.
fn position(body: &[u8]) -> Result<DVec3, Reply> {
    let v: Value =
        serde_json::from_slice(body).map_err(|e| error(400, "body", format!("not JSON: {e}")))?;
    let Some(obj) = v.as_object() else {
        return Err(error(
            400,
            "body",
            "must be a JSON object {\"position_m\": [x, y, z]}",
        ));
    };
    if let Some(k) = obj.keys().find(|k| *k != "position_m") {
        return Err(error(400, k, "unknown field; the only field is position_m"));
    }
    let bad = || {
        error(
            400,
            "position_m",
            "must be three finite numbers [x, y, z], world metres",
        )
    };
    let p = obj
        .get("position_m")
        .ok_or_else(|| error(400, "position_m", "missing: [x, y, z], world metres"))?;
    let xs: Vec<f64> = p
        .as_array()
        .ok_or_else(bad)?
        .iter()
        .map(|x| x.as_f64().filter(|x| x.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(bad)?;
    let [x, y, z] = xs[..] else {
        return Err(bad());
    };
    Ok(DVec3::new(x, y, z))
}

/// The route's answer to `method path` with `body`.
fn route(method: &str, path: &str, body: &[u8], control: &dyn ViewerControl) -> Reply {
    let slot = match path.strip_prefix("/viewers/") {
        Some(k) => match k.parse::<usize>() {
            Ok(k) => Some(k),
            Err(_) => {
                return error(404, "slot", format!("{k:?} is not a slot number"));
            }
        },
        None if path == "/viewers" => None,
        None => {
            return error(
                404,
                "path",
                format!("{path:?}: the routes are /viewers and /viewers/K"),
            );
        }
    };
    let result = match (method, slot) {
        ("GET", None) => Ok(Reply {
            status: 200,
            body: Value::Array(control.list().iter().map(slot_json).collect()),
        }),
        ("POST", None) => position(body).and_then(|p| {
            let k = control.add(p).map_err(viewer_error)?;
            Ok(Reply {
                status: 201,
                body: json!({ "slot": k, "active": true, "position_m": p.to_array() }),
            })
        }),
        ("PUT", Some(k)) => position(body).and_then(|p| {
            control.set_position(k, p).map_err(viewer_error)?;
            Ok(Reply {
                status: 200,
                body: json!({ "slot": k, "active": true, "position_m": p.to_array() }),
            })
        }),
        ("DELETE", Some(k)) => control.remove(k).map_err(viewer_error).map(|()| Reply {
            status: 200,
            body: json!({ "slot": k, "active": false }),
        }),
        (m, None) => Err(error(
            405,
            "method",
            format!("{m} /viewers: allowed are GET and POST"),
        )),
        (m, Some(_)) => Err(error(
            405,
            "method",
            format!("{m} /viewers/K: allowed are PUT and DELETE"),
        )),
    };
    result.unwrap_or_else(|r| r)
}

/// The endpoint's answers.
struct Control {
    token: Option<String>,
    control: Box<dyn ViewerControl>,
}

impl Control {
    fn answer(&self, r: &Request) -> Reply {
        if let Some(t) = &self.token {
            let sent = r
                .header("authorization")
                .and_then(|v| v.strip_prefix("Bearer "))
                .unwrap_or("");
            if !constant_time_eq(sent.as_bytes(), t.as_bytes()) {
                return error(
                    401,
                    "Authorization",
                    "missing or wrong token: send Authorization: Bearer TOKEN",
                );
            }
        }
        route(&r.method, &r.path, &r.body, &*self.control)
    }
}

fn json_response(reply: Reply) -> Response {
    let mut out = Response::new(reply.status, "application/json", reply.body.to_string());
    if reply.status == 401 {
        out.headers.push(("WWW-Authenticate", "Bearer".into()));
    }
    out
}

impl Handler for Control {
    fn handle(&self, r: &Request) -> Response {
        json_response(self.answer(r))
    }

    fn refusal(&self, status: u16, message: &str) -> Response {
        json_response(error(status, "body", message))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use holorig_core::scratch::ScratchDir;
    use std::io::{Read, Write};
    use std::net::TcpStream;
    use std::sync::Mutex;
    use std::sync::atomic::Ordering;
    use std::time::Duration;

    /// Slots in memory, with the pipeline's rules (the real one is tested at the end).
    #[derive(Default)]
    struct Slots(Mutex<Vec<Option<DVec3>>>);

    impl ViewerControl for Slots {
        fn list(&self) -> Vec<ViewerSlotInfo> {
            let s = self.0.lock().unwrap();
            s.iter()
                .enumerate()
                .map(|(k, p)| ViewerSlotInfo {
                    slot: k,
                    active: p.is_some(),
                    position_m: p.unwrap_or_default(),
                    generation: 0,
                    auto: None,
                })
                .collect()
        }
        fn add(&self, p: DVec3) -> Result<usize, ViewerError> {
            let mut s = self.0.lock().unwrap();
            let slots = s.len();
            let k = s
                .iter()
                .position(Option::is_none)
                .ok_or(ViewerError::NoFreeSlot { slots })?;
            s[k] = Some(p);
            Ok(k)
        }
        fn set_position(&self, k: usize, p: DVec3) -> Result<(), ViewerError> {
            let mut s = self.0.lock().unwrap();
            let slots = s.len();
            match s.get_mut(k) {
                None => Err(ViewerError::NoSuchSlot { slot: k, slots }),
                Some(None) => Err(ViewerError::Idle { slot: k }),
                Some(Some(q)) => {
                    *q = p;
                    Ok(())
                }
            }
        }
        fn remove(&self, k: usize) -> Result<(), ViewerError> {
            let mut s = self.0.lock().unwrap();
            let slots = s.len();
            match s.get_mut(k) {
                None => Err(ViewerError::NoSuchSlot { slot: k, slots }),
                Some(None) => Err(ViewerError::Idle { slot: k }),
                Some(p) => {
                    *p = None;
                    Ok(())
                }
            }
        }
    }

    fn two_slots() -> Box<dyn ViewerControl> {
        Box::new(Slots(Mutex::new(vec![
            Some(DVec3::new(1.0, 0.0, 1.0)),
            None,
        ])))
    }

    /// A fresh scratch directory and the path of a control socket in it (not there yet); the
    /// directory goes when the guard drops, so keep it while the socket is used.
    fn temp_socket(name: &str) -> (ScratchDir, PathBuf) {
        let dir = ScratchDir::new(&format!("control-{name}")).unwrap();
        let p = dir.join("control.sock");
        (dir, p)
    }

    /// One raw HTTP exchange: the status code and the JSON body.
    fn exchange(mut s: impl Read + Write, request: &str) -> (u16, Value) {
        s.write_all(request.as_bytes()).unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").expect("head and body");
        let code = head.split_whitespace().nth(1).unwrap().parse().unwrap();
        (code, serde_json::from_str(body).expect("JSON body"))
    }

    fn request(method: &str, path: &str, auth: Option<&str>, body: &str) -> String {
        let auth = auth.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
        format!(
            "{method} {path} HTTP/1.1\r\nHost: x\r\n{auth}Content-Length: {}\r\n\r\n{body}",
            body.len()
        )
    }

    fn unix(path: &Path, method: &str, at: &str, body: &str) -> (u16, Value) {
        exchange(
            UnixStream::connect(path).unwrap(),
            &request(method, at, None, body),
        )
    }

    #[test]
    fn viewers_are_listed_added_moved_and_removed_over_a_unix_socket() {
        let (_dir, path) = temp_socket("routes");
        let server =
            ControlServer::start(&Endpoint::Unix(path.clone()), None, two_slots()).unwrap();
        let (code, v) = unix(&path, "GET", "/viewers", "");
        assert_eq!(code, 200);
        assert_eq!(
            v,
            json!([
                {"slot": 0, "active": true, "position_m": [1.0, 0.0, 1.0]},
                {"slot": 1, "active": false, "position_m": [0.0, 0.0, 0.0]},
            ])
        );
        let (code, v) = unix(
            &path,
            "POST",
            "/viewers",
            r#"{"position_m": [0.5, -1, 1.25]}"#,
        );
        assert_eq!((code, v["slot"].clone()), (201, json!(1)));
        let (code, v) = unix(&path, "POST", "/viewers", r#"{"position_m": [0, 0, 1]}"#);
        assert_eq!((code, v["field"].clone()), (409, json!("slot")), "{v}");
        assert!(v["error"].as_str().unwrap().contains("no idle viewer slot"));
        let (code, _) = unix(&path, "PUT", "/viewers/1", r#"{"position_m": [2, 2, 2]}"#);
        assert_eq!(code, 200);
        let (code, v) = unix(&path, "DELETE", "/viewers/0", "");
        assert_eq!((code, v), (200, json!({"slot": 0, "active": false})));
        let (code, v) = unix(&path, "DELETE", "/viewers/0", "");
        assert_eq!((code, v["field"].clone()), (409, json!("slot")));
        let (_, v) = unix(&path, "GET", "/viewers", "");
        assert_eq!(v[0]["active"], json!(false));
        assert_eq!(v[1]["position_m"], json!([2.0, 2.0, 2.0]));
        drop(server);
        assert!(!path.exists(), "the socket file goes with the server");
    }

    #[test]
    fn bad_requests_get_4xx_bodies_naming_the_field() {
        let (_dir, path) = temp_socket("errors");
        let _server =
            ControlServer::start(&Endpoint::Unix(path.clone()), None, two_slots()).unwrap();
        let cases: [(&str, &str, &str, u16, &str); 10] = [
            ("POST", "/viewers", "{not json", 400, "body"),
            ("POST", "/viewers", "[1, 2, 3]", 400, "body"),
            (
                "POST",
                "/viewers",
                r#"{"position_m": [1, 2]}"#,
                400,
                "position_m",
            ),
            (
                "POST",
                "/viewers",
                r#"{"position_m": [1, "a", 2]}"#,
                400,
                "position_m",
            ),
            ("POST", "/viewers", r#"{}"#, 400, "position_m"),
            (
                "POST",
                "/viewers",
                r#"{"position_m": [1, 2, 3], "up": 1}"#,
                400,
                "up",
            ),
            (
                "PUT",
                "/viewers/9",
                r#"{"position_m": [1, 2, 3]}"#,
                404,
                "slot",
            ),
            (
                "PUT",
                "/viewers/one",
                r#"{"position_m": [1, 2, 3]}"#,
                404,
                "slot",
            ),
            ("PATCH", "/viewers/0", "", 405, "method"),
            ("GET", "/metrics", "", 404, "path"),
        ];
        for (method, at, body, code, field) in cases {
            let (got, v) = unix(&path, method, at, body);
            assert_eq!(
                (got, v["field"].as_str()),
                (code, Some(field)),
                "{method} {at} {body}: {v}"
            );
            assert!(v["error"].as_str().is_some_and(|e| !e.is_empty()));
        }
        // An idle slot cannot be moved.
        let (got, v) = unix(&path, "PUT", "/viewers/1", r#"{"position_m": [1, 2, 3]}"#);
        assert_eq!((got, v["field"].as_str()), (409, Some("slot")));
        // JSON has no NaN; a number too large for f64 is refused as such.
        let (got, v) = unix(
            &path,
            "POST",
            "/viewers",
            r#"{"position_m": [1e999, 0, 1]}"#,
        );
        assert_eq!(got, 400, "{v}");
        assert!(v["error"].as_str().unwrap().contains("out of range"), "{v}");
    }

    #[test]
    fn a_tcp_endpoint_checks_the_token() {
        let token = "0123456789abcdef-secret";
        let server = ControlServer::start(
            &Endpoint::Tcp("127.0.0.1:0".parse().unwrap()),
            Some(token.into()),
            two_slots(),
        )
        .unwrap();
        let &Endpoint::Tcp(addr) = server.endpoint() else {
            panic!("a TCP endpoint")
        };
        let tcp = |auth: Option<&str>| {
            exchange(
                TcpStream::connect(addr).unwrap(),
                &request("GET", "/viewers", auth, ""),
            )
        };
        for auth in [
            None,
            Some("wrong"),
            Some("0123456789abcdef-secreT"),
            Some(""),
        ] {
            let (code, v) = tcp(auth);
            assert_eq!(
                (code, v["field"].as_str()),
                (401, Some("Authorization")),
                "{auth:?}"
            );
        }
        let (code, v) = tcp(Some(token));
        assert_eq!(code, 200);
        assert_eq!(v.as_array().map(Vec::len), Some(2));
        // A token is required beyond loopback.
        let wide = Endpoint::Tcp("0.0.0.0:0".parse().unwrap());
        let e = ControlServer::start(&wide, Some("short".into()), two_slots()).err();
        assert!(e.is_some_and(|e| e.to_string().contains("not a loopback address")));
        assert!(ControlServer::start(&wide, Some(token.into()), two_slots()).is_ok());
    }

    #[test]
    fn a_live_socket_is_refused_and_a_stale_one_replaced() {
        let (_dir, path) = temp_socket("stale");
        let first = ControlServer::start(&Endpoint::Unix(path.clone()), None, two_slots()).unwrap();
        let e = ControlServer::start(&Endpoint::Unix(path.clone()), None, two_slots()).err();
        assert!(e.is_some_and(|e| e.to_string().contains("another server is listening")));
        drop(first);
        // A socket file left by a server that died: bound, never removed, nobody listening.
        drop(UnixListener::bind(&path).unwrap());
        assert!(path.exists());
        let second =
            ControlServer::start(&Endpoint::Unix(path.clone()), None, two_slots()).unwrap();
        assert_eq!(unix(&path, "GET", "/viewers", "").0, 200);
        drop(second);
        std::fs::write(&path, "not a socket").unwrap();
        let e = ControlServer::start(&Endpoint::Unix(path.clone()), None, two_slots()).err();
        assert!(e.is_some_and(|e| e.to_string().contains("not a socket")));
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn tokens_compare_equal_only_when_equal() {
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"abcd"));
        assert!(!constant_time_eq(b"", b"a"));
    }

    /// A small real pipeline (the sim rig, 32x32 single-wavelength holograms, null outputs):
    /// one viewer at the default rig's first position and `idle` idle slots; with each
    /// output's count of frames shown.
    pub(crate) fn small_pipeline(
        idle: usize,
    ) -> (
        holorig_pipeline::RunningPipeline,
        Vec<Arc<std::sync::atomic::AtomicU64>>,
    ) {
        let text = format!(
            "[source.sim]\nloop_frames = 0\n[hologram]\nwidth = 32\nheight = 32\nwavelengths_m = [520e-9]\n\
             [[viewers]]\nposition_m = [0.766044443118978, -0.6427876096865393, 1.0]\n{}",
            "[[slms]]\n".repeat(1 + idle)
        );
        let file = holorig_config::Rig::parse(&text, std::path::Path::new("small.toml")).unwrap();
        let rig = holorig_rig::sim_rig(&file).unwrap();
        let mut grouping = holorig_pipeline::group::GroupingConfig::for_rig(
            rig.grouping_offsets_us(),
            rig.config.fps,
        );
        grouping.max_wait = rig.suggested_max_wait();
        let config = holorig_rig::pipeline_config(&file, grouping);
        let geometry = holorig_rig::slm_geometry(&file);
        let shown: Vec<holorig_slm::NullOutput> = (0..1 + idle)
            .map(|_| holorig_slm::NullOutput::new(geometry.clone()))
            .collect();
        let counts: Vec<_> = shown.iter().map(|o| o.counter()).collect();
        let outputs = shown
            .into_iter()
            .map(|o| Box::new(o) as Box<dyn holorig_core::slm::SlmOutput>)
            .collect();
        let pipeline = holorig_pipeline::RunningPipeline::start(
            rig.sources(),
            &rig.extrinsics(),
            outputs,
            &config,
        )
        .unwrap();
        (pipeline, counts)
    }

    #[test]
    fn a_real_pipeline_gets_a_viewer_through_the_endpoint() {
        let (pipeline, counts) = small_pipeline(1);
        let (_dir, path) = temp_socket("pipeline");
        let server = ControlServer::start(
            &Endpoint::Unix(path.clone()),
            None,
            Box::new(pipeline.viewer_slots()),
        )
        .unwrap();
        let (code, v) = unix(&path, "POST", "/viewers", r#"{"position_m": [0, 1, 1]}"#);
        assert_eq!((code, v["slot"].clone()), (201, json!(1)), "{v}");
        let t0 = std::time::Instant::now();
        while counts[1].load(Ordering::Relaxed) == 0 {
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "slot 1 never showed a frame"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let (_, v) = unix(&path, "GET", "/viewers", "");
        assert_eq!(
            v[1],
            json!({"slot": 1, "active": true, "position_m": [0.0, 1.0, 1.0]})
        );
        assert_eq!(unix(&path, "DELETE", "/viewers/1", "").0, 200);
        assert_eq!(pipeline.viewer_count(), 1);
        drop(server);
        let report = pipeline.stop().unwrap();
        assert_eq!((report.viewers_added, report.viewers_removed), (1, 1));
    }
}
