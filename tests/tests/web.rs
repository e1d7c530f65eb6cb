//! The viewer server: handshake, late joiners, bad messages, many clients, token and origin.
use futures_util::{SinkExt, StreamExt};
use std::sync::Arc;
use std::time::Duration;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;
use wam_core::workstation::{Options, Workstation};
use wam_tests::shipped_model;
use wam_web::{serve, ServeOptions, Viewer, WebError};

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn start(dir: &std::path::Path) -> (Arc<Workstation>, Viewer) {
    start_with(dir, ServeOptions::default())
}

fn start_with(dir: &std::path::Path, opts: ServeOptions) -> (Arc<Workstation>, Viewer) {
    let lib = dir.join("lib");
    let ws = Arc::new(Workstation::new(shipped_model(), &lib, Options::for_library(&lib)).unwrap());
    let v = serve(ws.clone(), opts).unwrap();
    (ws, v)
}

async fn connect(v: &Viewer) -> Ws {
    tokio_tungstenite::connect_async(format!("ws://{}/ws", v.addr)).await.expect("websocket handshake").0
}

/// `N` pages, each past its catch-up (it has seen the scene's first poses).
async fn pages_at_the_scene<const N: usize>(v: &Viewer) -> [Ws; N] {
    let mut pages = Vec::new();
    for _ in 0..N {
        let mut s = connect(v).await;
        read_until(&mut s, |m| pose_step(m).is_some()).await;
        pages.push(s);
    }
    match pages.try_into() {
        Ok(pages) => pages,
        Err(_) => unreachable!("N pages were pushed"),
    }
}

/// Reads messages until `stop` says so (or 60 s pass); returns them as JSON or binary.
async fn read_until(s: &mut Ws, mut stop: impl FnMut(&Message) -> bool) -> Vec<Message> {
    let mut seen = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    loop {
        let m = tokio::time::timeout_at(deadline, s.next()).await.expect("timed out").expect("closed").expect("websocket error");
        let done = stop(&m);
        seen.push(m);
        if done {
            return seen;
        }
    }
}

fn json(m: &Message) -> Option<serde_json::Value> {
    match m {
        Message::Text(t) => serde_json::from_str(t.as_str()).ok(),
        _ => None,
    }
}

fn is_type(m: &Message, t: &str) -> bool {
    json(m).is_some_and(|v| v["type"] == t)
}

fn pose_step(m: &Message) -> Option<u32> {
    match m {
        Message::Binary(b) if b[0] == 1 => Some(u32::from_le_bytes([b[1], b[2], b[3], b[4]])),
        _ => None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_joiner_gets_hello_and_the_current_scene_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let (_ws, v) = start(dir.path());
    assert!(v.url.starts_with("http://127.0.0.1:"));
    let mut s = connect(&v).await;
    let msgs = read_until(&mut s, |m| pose_step(m).is_some()).await;
    let hello = json(&msgs[0]).unwrap();
    assert_eq!((hello["type"].as_str(), hello["version"].as_u64()), (Some("hello"), Some(1)));
    let ids: Vec<&str> = hello["controls"].as_array().unwrap().iter().map(|c| c["id"].as_str().unwrap()).collect();
    for id in ["task", "variant", "setting", "rollout", "preview", "stop", "checklist", "losses"] {
        assert!(ids.contains(&id), "{id} not declared: {ids:?}");
    }
    assert!(is_type(&msgs[1], "scene_reset"));
    let adds = msgs.iter().filter(|m| is_type(m, "scene_add")).count();
    assert!(adds > 30, "{adds} nodes");
    let Message::Binary(b) = msgs.last().unwrap() else { panic!() };
    let n = u32::from_le_bytes([b[9], b[10], b[11], b[12]]) as usize;
    assert_eq!(b.len(), 13 + 28 * n, "one pose per body");
    // Pages are served too, with three.js embedded.
    let page = http_get(&v.addr, "/");
    assert!(page.starts_with("HTTP/1.1 200") && page.contains("importmap"), "{page}");
    assert!(http_get(&v.addr, "/static/three.module.js").contains("200 OK"));
    assert!(http_get(&v.addr, "/static/nope.js").starts_with("HTTP/1.1 404"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_messages_are_refused_and_other_clients_carry_on() {
    let dir = tempfile::tempdir().unwrap();
    let (_ws, v) = start(dir.path());
    let [mut a, mut b, mut big] = pages_at_the_scene::<3>(&v).await;
    for bad in [
        "not json",
        r#"{"type":"launch_missiles"}"#,
        r#"{"type":"rollout","task":"fly","variant":"left","setting":"new","seed":0}"#,
        r#"{"type":"apply_memory","name":"x","extra":1}"#,
        r#"{"type":"stop","extra":1}"#,
    ] {
        a.send(Message::Text(bad.into())).await.unwrap();
        let m = read_until(&mut a, |m| is_type(m, "error")).await;
        let e = json(m.last().unwrap()).unwrap();
        assert!(!e["message"].as_str().unwrap().is_empty(), "{bad}");
    }
    a.send(Message::Binary(vec![1, 2, 3].into())).await.unwrap();
    let m = read_until(&mut a, |m| is_type(m, "error")).await;
    assert!(json(m.last().unwrap()).unwrap()["message"].as_str().unwrap().contains("binary"));
    // Oversized: that connection is closed with 1009 and a reason, nobody else's.
    let _ = big.send(Message::Text("x".repeat(20_000).into())).await;
    let closed = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            match big.next().await {
                Some(Ok(Message::Close(Some(f)))) => return u16::from(f.code) == 1009 && f.reason.contains("limited"),
                None | Some(Err(_)) | Some(Ok(Message::Close(None))) => return false,
                Some(Ok(_)) => {}
            }
        }
    })
    .await
    .unwrap_or(false);
    assert!(closed, "an oversized message closes its sender");
    // A valid command from `a` reaches `b` as a broadcast.
    a.send(Message::Text(r#"{"type":"show_scene","task":"stamp-paper","setting":"orig","seed":3}"#.into())).await.unwrap();
    let m = read_until(&mut b, |m| is_type(m, "scene_reset")).await;
    assert!(json(m.last().unwrap()).unwrap()["name"].as_str().unwrap().contains("stamp-paper"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_clients_all_receive_a_rollouts_poses() {
    let dir = tempfile::tempdir().unwrap();
    let (_ws, v) = start(dir.path());
    let mut clients = Vec::new();
    for _ in 0..20 {
        let mut c = connect(&v).await;
        read_until(&mut c, |m| pose_step(m).is_some()).await;
        clients.push(c);
    }
    clients[0].send(Message::Text(r#"{"type":"rollout","task":"deliver-drink","variant":"left","setting":"new","seed":4,"max_steps":12}"#.into())).await.unwrap();
    let mut tasks = Vec::new();
    for mut c in clients {
        tasks.push(tokio::spawn(async move {
            let msgs = read_until(&mut c, |m| is_type(m, "score")).await;
            let steps: Vec<u32> = msgs.iter().filter_map(pose_step).collect();
            let checklist = msgs.iter().any(|m| is_type(m, "checklist"));
            let camera = msgs.iter().filter(|m| matches!(m, Message::Binary(b) if b[0] == 2 && b[1] == 0)).count();
            (steps, checklist, camera)
        }));
    }
    for t in tasks {
        let (steps, checklist, camera) = t.await.unwrap();
        assert_eq!(steps, (0..12).collect::<Vec<u32>>(), "every step's poses, in order");
        assert!(checklist);
        assert_eq!(camera, 12);
    }
}

fn http_get(addr: &std::net::SocketAddr, path: &str) -> String {
    http_get_with(addr, path, "X-None: 0")
}

/// A GET with one more header line.
fn http_get_with(addr: &std::net::SocketAddr, path: &str, header: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{header}\r\nConnection: close\r\n\r\n").unwrap();
    let mut out = Vec::new();
    s.read_to_end(&mut out).unwrap();
    String::from_utf8_lossy(&out[..out.len().min(4000)]).to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn exposing_the_viewer_needs_a_token_and_cross_origin_pages_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let lib = dir.path().join("lib");
    let ws = Arc::new(Workstation::new(shipped_model(), &lib, Options::for_library(&lib)).unwrap());
    let open = ServeOptions { host: "0.0.0.0".parse().unwrap(), port: 0, token: None, ..Default::default() };
    match serve(ws.clone(), open) {
        Err(e @ WebError::NoToken(_)) => assert!(e.to_string().contains("without a token")),
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("served on 0.0.0.0 without a token"),
    }
    let v = serve(ws.clone(), ServeOptions { host: "0.0.0.0".parse().unwrap(), port: 0, token: Some("s3cret".into()), ..Default::default() }).unwrap();
    assert!(v.url.ends_with("/?token=s3cret"), "{}", v.url);
    let local: std::net::SocketAddr = format!("127.0.0.1:{}", v.addr.port()).parse().unwrap();
    assert!(http_get(&local, "/").starts_with("HTTP/1.1 401"));
    assert!(http_get(&local, "/?token=wrong").starts_with("HTTP/1.1 401"));
    let page = http_get(&local, "/?token=s3cret");
    assert!(page.starts_with("HTTP/1.1 200"));
    // The page's assets need the token too: in the query, or in the cookie the page came with.
    assert!(page.to_ascii_lowercase().contains("set-cookie: wam_token=s3cret;"), "{page}");
    for asset in ["/static/app.js", "/static/three.module.js", "/static/style.css"] {
        assert!(http_get(&local, asset).starts_with("HTTP/1.1 401"), "{asset} without the token");
        assert!(http_get(&local, &format!("{asset}?token=s3cret")).starts_with("HTTP/1.1 200"), "{asset} with the token");
        assert!(http_get_with(&local, asset, "Cookie: theme=dark; wam_token=s3cret").starts_with("HTTP/1.1 200"), "{asset} with the cookie");
        assert!(http_get_with(&local, asset, "Cookie: wam_token=wrong").starts_with("HTTP/1.1 401"), "{asset} with a wrong cookie");
    }
    assert!(tokio_tungstenite::connect_async(format!("ws://{local}/ws")).await.is_err(), "no token, no websocket");
    tokio_tungstenite::connect_async(format!("ws://{local}/ws?token=s3cret")).await.expect("with the token");
    // A page from another origin may not open the websocket.
    let mut req = format!("ws://{local}/ws?token=s3cret").into_client_request().unwrap();
    req.headers_mut().insert("Origin", "http://evil.example".parse().unwrap());
    assert!(tokio_tungstenite::connect_async(req).await.is_err(), "cross-origin refused");
    let mut req = format!("ws://{local}/ws?token=s3cret").into_client_request().unwrap();
    req.headers_mut().insert("Origin", format!("http://{local}").parse().unwrap());
    tokio_tungstenite::connect_async(req).await.expect("same origin accepted");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_episode_replays_in_the_viewer() {
    let dir = tempfile::tempdir().unwrap();
    let ds = wam_tests::stamp_dataset(&dir.path().join("d"));
    let r = wam_core::data::replay::replay_episode(&ds.robot, 0).unwrap();
    let steps = r.poses.len();
    let (_ws, v) = start(dir.path());
    let mut s = connect(&v).await;
    read_until(&mut s, |m| pose_step(m).is_some()).await;
    let again = wam_core::data::replay::replay_episode(&ds.robot, 0).unwrap();
    v.play_episode(r).unwrap();
    // The replay is a workstation job: a page's rollout or scene, or a second replay, cannot
    // interleave with it.
    s.send(Message::Text(r#"{"type":"rollout","task":"deliver-drink","variant":"left","setting":"new","seed":4,"max_steps":12}"#.into())).await.unwrap();
    s.send(Message::Text(r#"{"type":"show_scene","task":"stamp-paper","setting":"orig","seed":3}"#.into())).await.unwrap();
    let e = v.play_episode(again).unwrap_err();
    assert!(e.contains("busy with a replay"), "{e}");
    let msgs = read_until(&mut s, |m| json(m).is_some_and(|j| j["type"] == "job" && j["state"] == "done")).await;
    let refused: Vec<String> = msgs.iter().filter_map(json).filter(|j| j["type"] == "error").map(|j| j["message"].as_str().unwrap().to_string()).collect();
    assert_eq!(refused.len(), 2, "{refused:?}");
    assert!(refused.iter().all(|e| e.contains("busy with a replay")), "{refused:?}");
    assert!(msgs.iter().any(|m| json(m).is_some_and(|j| j["type"] == "job" && j["job"] == "replay" && j["state"] == "started")));
    let reset = msgs.iter().find_map(|m| json(m).filter(|j| j["type"] == "scene_reset")).expect("the episode's scene");
    assert!(reset["name"].as_str().unwrap().contains("stamp-paper"));
    assert_eq!(msgs.iter().filter_map(pose_step).count(), steps);
    let score = msgs.iter().find_map(|m| json(m).filter(|j| j["type"] == "score")).unwrap();
    assert!((score["progress"].as_f64().unwrap() - 1.0).abs() < 1e-9, "the expert's episode scores 1");
    assert!(msgs.iter().filter(|m| is_type(m, "milestone")).count() >= 3);
}

#[test]
fn stop_is_accepted_bare_and_refused_with_unknown_fields() {
    use wam_web::protocol::ClientMsg;
    assert!(matches!(serde_json::from_str::<ClientMsg>(r#"{"type":"stop"}"#), Ok(ClientMsg::Stop {})));
    let e = serde_json::from_str::<ClientMsg>(r#"{"type":"stop","extra":1}"#).unwrap_err().to_string();
    assert!(e.contains("extra"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dns_rebinding_page_cannot_reach_the_loopback_viewer() {
    use std::io::{Read, Write};
    let dir = tempfile::tempdir().unwrap();
    let (_ws, v) = start(dir.path());
    let port = v.addr.port();
    let get = |host: &str| -> String {
        let mut s = std::net::TcpStream::connect(v.addr).unwrap();
        write!(s, "GET / HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").unwrap();
        let mut out = Vec::new();
        s.read_to_end(&mut out).unwrap();
        String::from_utf8_lossy(&out[..out.len().min(400)]).to_string()
    };
    assert!(get(&format!("attacker.example:{port}")).starts_with("HTTP/1.1 403"));
    assert!(get(&format!("localhost:{port}")).starts_with("HTTP/1.1 200"));
    assert!(get(&format!("[::1]:{port}")).starts_with("HTTP/1.1 200"));
    // The websocket: Host and Origin both the attacker's, as a rebound page sends them.
    let mut req = format!("ws://{}/ws", v.addr).into_client_request().unwrap();
    req.headers_mut().insert("Host", format!("attacker.example:{port}").parse().unwrap());
    req.headers_mut().insert("Origin", format!("http://attacker.example:{port}").parse().unwrap());
    assert!(tokio_tungstenite::connect_async(req).await.is_err(), "rebound websocket refused");
    let mut req = format!("ws://{}/ws", v.addr).into_client_request().unwrap();
    req.headers_mut().insert("Origin", format!("http://{}", v.addr).parse().unwrap());
    tokio_tungstenite::connect_async(req).await.expect("the workstation's own page is accepted");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pages_are_capped_and_a_silent_page_is_disconnected() {
    use wam_web::MAX_PAGES;
    let dir = tempfile::tempdir().unwrap();
    let idle = Duration::from_millis(1500);
    let (_ws, v) = start_with(dir.path(), ServeOptions { idle_timeout: idle, ..Default::default() });
    // At most MAX_PAGES pages at once: one more is refused (503) until one leaves.
    let mut pages = Vec::new();
    for _ in 0..MAX_PAGES {
        pages.push(connect(&v).await);
    }
    match tokio_tungstenite::connect_async(format!("ws://{}/ws", v.addr)).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 503),
        other => panic!("page {} was not refused: {:?}", MAX_PAGES + 1, other.map(|_| ())),
    }
    let mut left = pages.pop().unwrap();
    left.close(None).await.unwrap();
    drop(left);
    drop(pages);
    tokio::time::sleep(Duration::from_millis(300)).await;
    // A page that reads (and so answers the pings) stays; one that reads nothing is closed
    // after the idle timeout, with 1001 and a reason.
    let mut live = connect(&v).await;
    // The silent page: a websocket handshake by hand on a raw socket, then nothing read or
    // written, as a hung tab would (a client library would answer the pings when polled).
    let silent = std::thread::spawn({
        let addr = v.addr;
        move || {
            use std::io::{Read, Write};
            let mut s = std::net::TcpStream::connect(addr).unwrap();
            write!(s, "GET /ws HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n").unwrap();
            std::thread::sleep(3 * idle);
            s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
            let mut bytes = Vec::new();
            let _ = s.read_to_end(&mut bytes); // ends when the server has closed the connection
            bytes
        }
    });
    let until = tokio::time::Instant::now() + 3 * idle;
    while tokio::time::Instant::now() < until {
        match tokio::time::timeout(Duration::from_millis(100), live.next()).await {
            Ok(Some(Ok(Message::Close(f)))) => panic!("a page that answers was closed: {f:?}"),
            Ok(None) | Ok(Some(Err(_))) => panic!("a page that answers was dropped"),
            _ => {}
        }
    }
    let bytes = tokio::task::spawn_blocking(move || silent.join().unwrap()).await.unwrap();
    assert!(bytes.starts_with(b"HTTP/1.1 101"), "no upgrade: {:?}", String::from_utf8_lossy(&bytes[..bytes.len().min(200)]));
    // The server's close frame (unmasked): 0x88, length, code 1001 (0x03 0xE9), the reason.
    let at = bytes.windows(4).position(|w| w[0] == 0x88 && w[2] == 0x03 && w[3] == 0xE9).expect("the silent page got no close frame with code 1001");
    let reason = String::from_utf8_lossy(&bytes[at + 4..at + 2 + bytes[at + 1] as usize]).to_string();
    assert!(reason.contains("no answer"), "{reason}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_page_is_rate_limited_and_its_scene_requests_coalesced() {
    let dir = tempfile::tempdir().unwrap();
    let (_ws, v) = start(dir.path());
    let [mut flood, mut other] = pages_at_the_scene::<2>(&v).await;
    // 2000 scene requests as fast as a page can send them, the last for another task: a few
    // scenes are built, the last one is the last request's.
    let t0 = std::time::Instant::now();
    for i in 0..2000 {
        let task = if i == 1999 { "stamp-paper" } else { "table-bussing" };
        flood.send(Message::Text(format!(r#"{{"type":"show_scene","task":"{task}","setting":"orig","seed":{i}}}"#).into())).await.unwrap();
    }
    let mut resets = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    while let Ok(Some(Ok(m))) = tokio::time::timeout_at(deadline, other.next()).await {
        if let Some(j) = json(&m).filter(|j| j["type"] == "scene_reset") {
            let name = j["name"].as_str().unwrap().to_string();
            let last = name.contains("stamp-paper");
            resets.push(name);
            if last {
                break;
            }
        }
    }
    assert!(resets.last().is_some_and(|n| n.contains("stamp-paper")), "the latest scene request was not built: {resets:?}");
    assert!(resets.len() < 200, "{} scenes built for 2000 requests sent in {:?}", resets.len(), t0.elapsed());
    // 500 malformed messages: a burst is answered, the rest dropped with one counted notice,
    // and the server still answers at once (a new page gets its hello).
    for _ in 0..500 {
        flood.send(Message::Text("not json".into())).await.unwrap();
    }
    let mut errors = Vec::new();
    while let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_millis(1500), flood.next()).await {
        if let Some(j) = json(&m).filter(|j| j["type"] == "error") {
            errors.push(j["message"].as_str().unwrap().to_string());
        }
    }
    assert!(errors.len() < 100, "{} error replies to 500 messages", errors.len());
    assert!(errors.iter().any(|e| e.contains("too many messages") && e.contains("dropped")), "{errors:?}");
    let t = std::time::Instant::now();
    let mut late = connect(&v).await;
    read_until(&mut late, |m| is_type(m, "hello")).await;
    assert!(t.elapsed() < Duration::from_secs(2), "a new page waited {:?} for its hello", t.elapsed());
}

/// A random message a careless or hostile page might send: random text, random JSON, or a
/// valid command mutated (characters flipped, dropped, duplicated; fields added or removed).
fn random_message(rng: &mut impl rand::Rng) -> Message {
    const VALID: [&str; 7] = [
        r#"{"type":"rollout","task":"deliver-drink","variant":"left","setting":"new","seed":4,"max_steps":2}"#,
        r#"{"type":"preview","task":"table-bussing","setting":"orig","seed":1}"#,
        r#"{"type":"adapt","task":"swap-place"}"#,
        r#"{"type":"stop"}"#,
        r#"{"type":"apply_memory","name":"keep"}"#,
        r#"{"type":"show_scene","task":"stamp-paper","setting":"orig","seed":3}"#,
        r#"{"type":"show_scene","task":"transfer-bottle","setting":"new","seed":18446744073709551615}"#,
    ];
    fn json_value(rng: &mut impl rand::Rng, depth: u32) -> serde_json::Value {
        use serde_json::Value;
        match rng.gen_range(0..if depth > 2 { 4 } else { 6 }) {
            0 => Value::Null,
            1 => Value::from(rng.gen::<i64>()),
            2 => Value::from(rng.gen::<f64>() * 1e300),
            3 => Value::from(["rollout", "stop", "", "type", "as-shown", "../../etc/passwd"][rng.gen_range(0..6)]),
            4 => Value::Array((0..rng.gen_range(0..4)).map(|_| json_value(rng, depth + 1)).collect()),
            _ => Value::Object((0..rng.gen_range(0..4)).map(|i| (["type", "task", "seed", "name", "x"][i % 5].to_string(), json_value(rng, depth + 1))).collect()),
        }
    }
    match rng.gen_range(0..10) {
        0 => Message::Binary((0..rng.gen_range(0..64)).map(|_| rng.gen::<u8>()).collect::<Vec<u8>>().into()),
        1 => Message::Text((0..rng.gen_range(0..200)).map(|_| rng.gen::<char>()).collect::<String>().into()),
        2 | 3 => Message::Text(json_value(rng, 0).to_string().into()),
        _ => {
            let mut s: Vec<char> = VALID[rng.gen_range(0..VALID.len())].chars().collect();
            for _ in 0..rng.gen_range(0..4) {
                let at = rng.gen_range(0..s.len());
                match rng.gen_range(0..4) {
                    0 => s[at] = rng.gen_range(' '..='~'),
                    1 => {
                        s.remove(at);
                    }
                    2 => s.insert(at, s[at]),
                    _ => s.splice(at..at, r#","extra":1"#.chars()).for_each(drop),
                }
                if s.is_empty() {
                    break;
                }
            }
            Message::Text(s.into_iter().collect::<String>().into())
        }
    }
}

/// Issue 15: 3 000 random and mutated messages from 25 pages at once, each page paced under
/// the rate limit so that every message is parsed (and, when it is a valid command, run):
/// nothing panics, no page but a misbehaving one is disconnected, the server answers a new
/// page at once afterwards, and the library's memories are all still there.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thousands_of_random_and_mutated_messages_break_nothing() {
    use rand::SeedableRng;
    let dir = tempfile::tempdir().unwrap();
    let lib = wam_core::memory::Library::open(&dir.path().join("lib")).unwrap();
    lib.save("keep", &wam_tests::seeded_memory("another-model", "deliver-drink", 1, 64), false).unwrap();
    let (_ws, v) = start(dir.path());
    let mut pages = Vec::new();
    for p in 0..25u64 {
        let (mut tx, mut rx) = connect(&v).await.split();
        let sent = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let sent_r = sent.clone();
        pages.push(tokio::spawn(async move {
            // Drain what the server sends (a page that does not read is closed, by design);
            // the connection must last until this page has sent everything and closes it.
            let reader = tokio::spawn(async move {
                let mut errors = 0;
                loop {
                    match rx.next().await {
                        Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return (errors, !sent_r.load(std::sync::atomic::Ordering::SeqCst)),
                        Some(Ok(m)) => errors += usize::from(is_type(&m, "error")),
                    }
                }
            });
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1500 + p);
            for _ in 0..120 {
                tx.send(random_message(&mut rng)).await.unwrap();
                // 18 a second: under the page's 20 (the first 40 could come at once).
                tokio::time::sleep(Duration::from_millis(55)).await;
            }
            tx.send(Message::Text(r#"{"type":"stop"}"#.into())).await.unwrap();
            // The replies to the last messages.
            tokio::time::sleep(Duration::from_millis(500)).await;
            sent.store(true, std::sync::atomic::Ordering::SeqCst);
            tx.close().await.unwrap();
            reader.await.unwrap()
        }));
    }
    let mut errors = 0;
    for p in pages {
        let (e, closed_early) = tokio::time::timeout(Duration::from_secs(120), p).await.expect("a page hung").expect("a page's task panicked");
        assert!(!closed_early, "the server closed a page that sent only small messages at its rate");
        errors += e;
    }
    eprintln!("{errors} error replies to 3 000 random messages");
    // Most messages were refused, each with an error reply (the valid rest ran or was busy).
    assert!(errors > 1500, "{errors} error replies to 3 000 random messages");
    // The server is alive and answers a new page at once; the library lost nothing.
    let t = std::time::Instant::now();
    let mut late = connect(&v).await;
    read_until(&mut late, |m| is_type(m, "hello")).await;
    assert!(t.elapsed() < Duration::from_secs(5), "a new page waited {:?} for its hello", t.elapsed());
    assert!(lib.read("keep").is_ok(), "the library's memory is gone or damaged");
}
