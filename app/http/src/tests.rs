use super::*;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

fn echo(r: &Request) -> Response {
    Response::text(200, format!("{} {} {}\n", r.method, r.path, r.body.len()))
}

fn tcp_server(limits: Limits) -> (Server, SocketAddr) {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = l.local_addr().expect("addr");
    let s = Server::start("test-http", Listener::Tcp(l), limits, Arc::new(echo)).expect("start");
    (s, addr)
}

/// Send `request` and read the answer: (status, body); status 0 when the server closed
/// without answering.
fn exchange(addr: SocketAddr, request: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    // A server that answers before the whole request is sent may reset the rest: fine.
    let _ = s.write_all(request);
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

const GET: &[u8] = b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n";

#[test]
fn a_request_is_answered_and_oversized_or_malformed_ones_are_refused() {
    let (server, addr) = tcp_server(Limits::default());
    assert_eq!(exchange(addr, GET), (200, "GET /metrics 0\n".into()));
    let post = b"POST /viewers HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\n\r\nhello";
    assert_eq!(exchange(addr, post), (200, "POST /viewers 5\n".into()));

    let long_line = format!("GET /{} HTTP/1.1\r\nHost: x\r\n\r\n", "a".repeat(20_000));
    assert_eq!(exchange(addr, long_line.as_bytes()).0, 431, "request line");
    let mut many = String::from("GET / HTTP/1.1\r\n");
    for i in 0..100 {
        many.push_str(&format!("X-{i}: y\r\n"));
    }
    many.push_str("\r\n");
    assert_eq!(exchange(addr, many.as_bytes()).0, 431, "header count");
    let big = format!(
        "GET / HTTP/1.1\r\nHost: x\r\nX-Big: {}\r\n\r\n",
        "b".repeat(9000)
    );
    assert_eq!(exchange(addr, big.as_bytes()).0, 431, "one large header");
    let declared = b"POST / HTTP/1.1\r\nHost: x\r\nContent-Length: 1000000000\r\n\r\n";
    let (status, body) = exchange(addr, declared);
    assert_eq!(status, 413, "declared body");
    assert!(body.contains("at most 16384 bytes"), "{body}");
    let mut chunked = b"POST / HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n".to_vec();
    for _ in 0..20 {
        chunked.extend_from_slice(b"1000\r\n");
        chunked.extend_from_slice(&[b'z'; 4096]);
        chunked.extend_from_slice(b"\r\n");
    }
    chunked.extend_from_slice(b"0\r\n\r\n");
    assert_eq!(
        exchange(addr, &chunked).0,
        413,
        "chunked body over the limit"
    );
    for bad in [
        &b"GARBAGE\r\n\r\n"[..],
        b"GET / HTTP/9.9\r\n\r\n",
        b"GET / HTTP/1.1\r\nno colon here\r\n\r\n",
        b"\x00\x01\x02\xff\r\n\r\n",
        b"POST / HTTP/1.1\r\nContent-Length: nine\r\n\r\n",
    ] {
        assert_eq!(
            exchange(addr, bad).0,
            400,
            "{:?}",
            String::from_utf8_lossy(bad)
        );
    }
    // Still serving after all of them.
    assert_eq!(exchange(addr, GET).0, 200);
    let f = server.figures();
    assert!(f.refused >= 10, "{f:?}");
    assert_eq!(f.answered, 3, "{f:?}");
}

#[test]
fn limits_out_of_range_are_refused_naming_them() {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let limits = Limits {
        max_head_bytes: 100,
        ..Limits::default()
    };
    let e = Server::start("metrics", Listener::Tcp(l), limits, Arc::new(echo))
        .err()
        .expect("refused");
    assert_eq!(
        e.to_string(),
        "metrics: max_head_bytes: 100 bytes: at least 8192"
    );
}

#[test]
fn a_unix_socket_is_served() {
    let dir = holorig_core::scratch::ScratchDir::new("http").expect("scratch dir");
    let path = dir.join("s.sock");
    let l = std::os::unix::net::UnixListener::bind(&path).expect("bind");
    let server =
        Server::start("unix", Listener::Unix(l), Limits::default(), Arc::new(echo)).expect("start");
    let mut s = std::os::unix::net::UnixStream::connect(&path).expect("connect");
    s.write_all(GET).expect("write");
    let mut out = String::new();
    s.read_to_string(&mut out).expect("read");
    drop(server);
    assert!(out.starts_with("HTTP/1.1 200"), "{out}");
}

/// Resident memory of this process, KiB.
fn rss_kib() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .expect("VmRSS")
}

/// A client that sends its request a byte at a time, 50 ms apart, over and over: each
/// connection is cut at the head time limit and it starts again.
fn trickle(addr: SocketAddr, stop: &AtomicBool) -> u64 {
    let mut cut = 0;
    while !stop.load(Ordering::Relaxed) {
        let Ok(mut s) = TcpStream::connect(addr) else {
            continue;
        };
        for b in b"GET /metrics HTTP/1.1\r\nX-Slow: "
            .iter()
            .chain([b'a'; 1000].iter())
        {
            if stop.load(Ordering::Relaxed) || s.write_all(&[*b]).is_err() {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        cut += 1;
    }
    cut
}

#[test]
fn slow_clients_floods_and_oversized_requests_cost_a_slot_never_the_service() {
    let limits = Limits {
        max_connections: 24,
        head_timeout: Duration::from_millis(500),
        request_timeout: Duration::from_secs(1),
        ..Limits::default()
    };
    let (server, addr) = tcp_server(limits);
    for _ in 0..300 {
        assert_eq!(exchange(addr, GET).0, 200);
    }
    let rss_before = rss_kib();
    let stop = Arc::new(AtomicBool::new(false));
    std::thread::scope(|scope| {
        let tricklers: Vec<_> = (0..8)
            .map(|_| {
                let stop = Arc::clone(&stop);
                scope.spawn(move || trickle(addr, &stop))
            })
            .collect();
        // Oversized and malformed requests, over and over.
        let abusive = {
            let stop = Arc::clone(&stop);
            scope.spawn(move || {
                let huge = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(1 << 20));
                let mut n = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    for r in [
                        huge.as_bytes(),
                        b"POST / HTTP/1.1\r\nContent-Length: 99999999999\r\n\r\n",
                        b"\xff\xfe garbage\r\n\r\n",
                    ] {
                        let (status, _) = exchange(addr, r);
                        assert!(matches!(status, 0 | 400 | 413 | 431 | 503), "{status}");
                        n += 1;
                    }
                }
                n
            })
        };
        // The flood: 10,000 requests from two clients as fast as they go.
        let flood: Vec<_> = (0..2)
            .map(|_| {
                scope.spawn(move || {
                    let mut ok = 0u32;
                    for _ in 0..5000 {
                        let (status, _) = exchange(addr, GET);
                        assert!(matches!(status, 200 | 503), "flood got {status}");
                        ok += u32::from(status == 200);
                    }
                    ok
                })
            })
            .collect();
        // The healthy client, meanwhile.
        let mut times = Vec::new();
        while !flood.iter().all(|f| f.is_finished()) || times.len() < 200 {
            let t = Instant::now();
            let (status, body) = exchange(addr, GET);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            assert_eq!((status, body.as_str()), (200, "GET /metrics 0\n"));
            std::thread::sleep(Duration::from_millis(5));
        }
        let flooded: u32 = flood.into_iter().map(|f| f.join().expect("flood")).sum();
        stop.store(true, Ordering::Relaxed);
        let cut: u64 = tricklers
            .into_iter()
            .map(|t| t.join().expect("trickler"))
            .sum();
        let abused = abusive.join().expect("abusive");
        times.sort_by(f64::total_cmp);
        let p99 = times[(times.len() * 99).div_ceil(100) - 1];
        let rss_after = rss_kib();
        eprintln!(
            "healthy: {} requests, p50 {:.2} ms, p99 {p99:.2} ms; flood {flooded}/10000 answered; {cut} trickled connections cut; {abused} abusive requests; RSS {rss_before} -> {rss_after} KiB; {:?}",
            times.len(),
            times[times.len() / 2],
            server.figures()
        );
        assert!(p99 < 100.0, "healthy client p99 {p99:.1} ms");
        assert!(flooded >= 9_900, "flood answered {flooded} of 10000");
        assert!(cut >= 8, "tricklers were cut {cut} times");
        // Flat: what a connection holds is returned when it closes.
        assert!(
            rss_after < rss_before + 16 * 1024,
            "memory grew from {rss_before} to {rss_after} KiB"
        );
    });
    let f = server.figures();
    assert!(f.timed_out >= 8, "{f:?}");
    assert!(f.refused > 0, "{f:?}");
}

#[test]
fn in_memory_exchanges_go_through_the_same_parser_and_limits() {
    let m = InMemory::new(Limits::default(), Arc::new(echo)).expect("in memory");
    let ok = String::from_utf8(m.exchange(GET)).expect("text");
    assert!(ok.starts_with("HTTP/1.1 200"), "{ok}");
    assert!(ok.ends_with("GET /metrics 0\n"), "{ok}");
    let big = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(20_000));
    let refused = String::from_utf8(m.exchange(big.as_bytes())).expect("text");
    assert!(refused.starts_with("HTTP/1.1 431"), "{refused}");
    let declared = b"POST / HTTP/1.1\r\nContent-Length: 99999999\r\n\r\n";
    let refused = String::from_utf8(m.exchange(declared)).expect("text");
    assert!(refused.starts_with("HTTP/1.1 413"), "{refused}");
    // Half a request: closed without an answer, at once.
    let t = Instant::now();
    assert!(m.exchange(b"GET /metr").is_empty());
    assert!(t.elapsed() < Duration::from_secs(1));
}

#[test]
fn connections_beyond_the_limit_get_503_at_once_and_slots_come_back() {
    let limits = Limits {
        max_connections: 4,
        head_timeout: Duration::from_millis(400),
        request_timeout: Duration::from_millis(800),
        ..Limits::default()
    };
    let (server, addr) = tcp_server(limits);
    // Four clients that connect and send nothing hold every slot.
    let idle: Vec<TcpStream> = (0..4)
        .map(|_| TcpStream::connect(addr).expect("connect"))
        .collect();
    std::thread::sleep(Duration::from_millis(100));
    let t = Instant::now();
    assert_eq!(exchange(addr, GET).0, 503);
    assert!(t.elapsed() < Duration::from_millis(300), "answered at once");
    // Their head time runs out: the slots are free again.
    std::thread::sleep(Duration::from_millis(600));
    assert_eq!(exchange(addr, GET).0, 200);
    drop(idle);
    let f = server.figures();
    assert_eq!(f.busy, 1, "{f:?}");
    assert!(f.timed_out >= 4, "{f:?}");
}
