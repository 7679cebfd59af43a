//! Live-view load during a run (`bench-client --viewers N --web-addr HOST:PORT`): N viewers,
//! each polling `/api/live` at 30 Hz as an open page does, over plain HTTP/1.0 (one connection
//! per poll), so the streams' RTTs can be compared with and without watchers.

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};

/// How often each viewer polls, Hz (the page's own rate).
pub const VIEWER_RATE: f64 = 30.0;

/// What the viewers did.
#[derive(Debug, Clone, Default)]
pub struct ViewerReport {
    /// Polls answered with 200.
    pub polls: u64,
    /// Polls that failed (connection or non-200), with the first reason.
    pub failed: u64,
    /// The first failure.
    pub first_error: Option<String>,
    /// Body bytes read.
    pub bytes: u64,
    /// Seconds the viewers ran.
    pub seconds: f64,
}

impl ViewerReport {
    /// One line for the summary.
    pub fn summary(&self, viewers: usize) -> String {
        format!(
            "\nviewers {viewers}: {} polls ({:.1}/s each), {} failed{}, {:.0} bytes/poll",
            self.polls,
            self.polls as f64 / self.seconds.max(1e-9) / viewers.max(1) as f64,
            self.failed,
            self.first_error
                .as_deref()
                .map(|e| format!(" (first: {e})"))
                .unwrap_or_default(),
            self.bytes as f64 / self.polls.max(1) as f64,
        )
    }
}

/// One `GET /api/live`: the body length, or why it failed.
async fn poll(addr: &str, token: Option<&str>) -> Result<usize, String> {
    let mut s = tokio::net::TcpStream::connect(addr)
        .await
        .map_err(|e| format!("connect {addr}: {e}"))?;
    let auth = token
        .map(|t| format!("authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    s.write_all(format!("GET /api/live HTTP/1.0\r\nHost: {addr}\r\n{auth}\r\n").as_bytes())
        .await
        .map_err(|e| e.to_string())?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&buf);
    let (head, body) = text.split_once("\r\n\r\n").ok_or("not an HTTP answer")?;
    let status = head.split_whitespace().nth(1).unwrap_or("?");
    if status != "200" {
        return Err(format!("HTTP {status}: {body}"));
    }
    Ok(body.len())
}

/// Runs `viewers` pollers of `addr` until `stop` turns true.
pub async fn run(
    addr: String,
    viewers: usize,
    token: Option<String>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> ViewerReport {
    let began = Instant::now();
    let tasks: Vec<_> = (0..viewers)
        .map(|_| {
            let (addr, token, mut stop) = (addr.clone(), token.clone(), stop.clone());
            tokio::spawn(async move {
                let mut r = ViewerReport::default();
                let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / VIEWER_RATE));
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                loop {
                    tokio::select! {
                        _ = tick.tick() => {}
                        _ = stop.wait_for(|s| *s) => break,
                    }
                    match poll(&addr, token.as_deref()).await {
                        Ok(n) => {
                            r.polls += 1;
                            r.bytes += n as u64;
                        }
                        Err(e) => {
                            r.failed += 1;
                            r.first_error.get_or_insert(e);
                        }
                    }
                }
                r
            })
        })
        .collect();
    let _ = stop.wait_for(|s| *s).await;
    let mut total = ViewerReport::default();
    for t in tasks {
        if let Ok(r) = t.await {
            total.polls += r.polls;
            total.failed += r.failed;
            total.bytes += r.bytes;
            if total.first_error.is_none() {
                total.first_error = r.first_error;
            }
        }
    }
    total.seconds = began.elapsed().as_secs_f64();
    total
}
