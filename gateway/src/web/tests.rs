//! The dashboard's HTTP shell over loopback, on an in-memory mount.

use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use torus_protocol::can::TelescopeState;

use super::{WebConfig, WebServer};
use crate::testing::{FakeMount, status};

async fn server() -> (
    std::net::SocketAddr,
    Arc<WebServer<Arc<FakeMount>>>,
    Arc<FakeMount>,
) {
    let mount = Arc::new(FakeMount::new(status(TelescopeState::Tracking, 0)));
    let web = Arc::new(WebServer::new(Arc::clone(&mount), WebConfig::default()));
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(Arc::clone(&web).serve(listener, std::future::pending()));
    (addr, web, mount)
}

/// One request; the whole answer (the server closes after it, `Connection: close`).
async fn ask(addr: std::net::SocketAddr, request: &str) -> String {
    let mut s = TcpStream::connect(addr).await.expect("connect");
    s.write_all(request.as_bytes()).await.expect("write");
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut out))
        .await
        .expect("answered in time")
        .expect("read");
    String::from_utf8_lossy(&out).into_owned()
}

fn get(path: &str) -> String {
    format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_its_files_and_frames_are_served_and_nothing_else() {
    let (addr, web, _mount) = server().await;
    let page = ask(addr, &get("/")).await;
    assert!(page.starts_with("HTTP/1.1 200"), "{page}");
    assert!(page.contains("text/html") && page.contains("/app.js"));
    for path in [
        "/app.js",
        "/style.css",
        "/vendor/uPlot.iife.min.js",
        "/vendor/uPlot.LICENSE",
    ] {
        let r = ask(addr, &get(path)).await;
        assert!(r.starts_with("HTTP/1.1 200"), "{path}: {r:.200}");
    }
    // The frame loop runs: a frame with the telescope's state.
    let mut frame = String::new();
    for _ in 0..50 {
        frame = ask(addr, &get("/api/frame")).await;
        if frame.contains("\"telescope\":{") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(frame.contains("\"state\":\"Tracking\""), "{frame}");
    let missing = ask(addr, &get("/../etc/passwd")).await;
    assert!(missing.starts_with("HTTP/1.1 404"), "{missing}");
    let post = ask(
        addr,
        "POST /api/frame HTTP/1.1\r\nHost: x\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{}",
    )
    .await;
    assert!(post.starts_with("HTTP/1.1 405"), "{post}");
    assert!(post.contains("only shows"));
    let garbage = ask(addr, "\x16\x03\x01 not http\r\n\r\n").await;
    assert!(
        garbage.is_empty() || garbage.starts_with("HTTP/1.1 400"),
        "{garbage}"
    );
    assert!(web.report().requests >= 8);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_stream_frames_to_every_browser() {
    let (addr, web, _mount) = server().await;
    let mut streams = Vec::new();
    for _ in 0..3 {
        let mut s = TcpStream::connect(addr).await.expect("connect");
        s.write_all(get("/api/events").as_bytes())
            .await
            .expect("write");
        streams.push(s);
    }
    for s in &mut streams {
        let mut seen = String::new();
        let mut buf = [0u8; 8192];
        while seen.matches("data: {").count() < 3 {
            let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut buf))
                .await
                .expect("frames keep coming")
                .expect("read");
            assert!(n > 0, "stream ended: {seen}");
            seen.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
        assert!(seen.contains("text/event-stream"), "{seen:.300}");
    }
    assert_eq!(web.report().streams, 3);
    drop(streams);
}
