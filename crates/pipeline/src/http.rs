//! The viewer's HTTP/1.1 server, small and bounded: one request per connection (answered with
//! `Connection: close`), a request head of at most [`MAX_HEAD_BYTES`], a read and write timeout,
//! and at most [`MAX_CONNECTIONS`] connections served at once (more are answered 503 and closed).
//! No request can make it allocate beyond the head's bound, block it for longer than the
//! timeout, or take its thread count past the bound.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The most bytes of a request head (request line and headers) read.
pub const MAX_HEAD_BYTES: usize = 16 * 1024;
/// Connections served at once.
pub const MAX_CONNECTIONS: usize = 32;
/// How long a connection may take to send its head, or to take the reply.
pub const TIMEOUT: Duration = Duration::from_secs(10);

/// A parsed request head.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    /// `GET`, `HEAD`, ...
    pub method: String,
    /// The request target as sent (path and optional query).
    pub url: String,
    /// The `Host` header, if one was sent.
    pub host: Option<String>,
}

/// A reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    /// HTTP status.
    pub status: u16,
    /// `Content-Type`.
    pub content_type: &'static str,
    /// Body.
    pub body: Vec<u8>,
}

/// A plain-text reply.
pub fn text(status: u16, message: String) -> Reply {
    Reply {
        status,
        content_type: "text/plain; charset=utf-8",
        body: message.into_bytes(),
    }
}

/// Parses a complete request head (up to and including the empty line): the error is the reply
/// to send (400 for what is not HTTP, 431 for a head past [`MAX_HEAD_BYTES`]).
pub fn parse_head(head: &[u8]) -> Result<Request, Reply> {
    if head.len() > MAX_HEAD_BYTES {
        return Err(text(
            431,
            format!("the request head is over {MAX_HEAD_BYTES} bytes"),
        ));
    }
    let bad = |why: &str| text(400, format!("not an HTTP request: {why}"));
    let head = std::str::from_utf8(head).map_err(|_| bad("the head is not UTF-8"))?;
    let mut lines = head.split("\r\n").flat_map(|l| l.split('\n'));
    let request_line = lines.next().unwrap_or("");
    let mut parts = request_line.split(' ');
    let (Some(method), Some(url), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad("the request line is not 'METHOD TARGET VERSION'"));
    };
    if method.is_empty() || !method.bytes().all(|b| b.is_ascii_uppercase()) {
        return Err(bad("the method is not a word in capitals"));
    }
    if !version.starts_with("HTTP/1.") {
        return Err(bad("only HTTP/1.x is spoken here"));
    }
    let mut host = None;
    for line in lines.take_while(|l| !l.is_empty()) {
        let Some((name, value)) = line.split_once(':') else {
            return Err(bad("a header line without ':'"));
        };
        if name.eq_ignore_ascii_case("host") {
            if host.is_some() {
                return Err(bad("two Host headers"));
            }
            host = Some(value.trim().to_string());
        }
    }
    Ok(Request {
        method: method.to_string(),
        url: url.to_string(),
        host,
    })
}

/// Reads a request head from `stream`: up to the empty line, at most [`MAX_HEAD_BYTES`].
pub fn read_head(stream: &mut impl Read) -> Result<Vec<u8>, Reply> {
    let mut head = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        let n = match stream.read(&mut chunk) {
            Ok(0) => return Err(text(400, "the connection closed mid-request".into())),
            Ok(n) => n,
            Err(err) => return Err(text(408, format!("reading the request: {err}"))),
        };
        head.extend_from_slice(&chunk[..n]);
        if let Some(end) = find_end(&head) {
            head.truncate(end);
            return Ok(head);
        }
        if head.len() > MAX_HEAD_BYTES {
            return Err(text(
                431,
                format!("the request head is over {MAX_HEAD_BYTES} bytes"),
            ));
        }
    }
}

/// One past the head's blank line (`\r\n\r\n` or `\n\n`), if it has arrived.
fn find_end(bytes: &[u8]) -> Option<usize> {
    let crlf = bytes
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map(|p| p + 4);
    let lf = bytes.windows(2).position(|w| w == b"\n\n").map(|p| p + 2);
    match (crlf, lf) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        421 => "Misdirected Request",
        431 => "Request Header Fields Too Large",
        500 => "Internal Server Error",
        503 => "Service Unavailable",
        _ => "",
    }
}

/// Writes `reply` (its body unless `head_only`) and closes.
fn send(stream: &mut TcpStream, reply: &Reply, head_only: bool) -> std::io::Result<()> {
    write!(
        stream,
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\nCache-Control: no-store\r\n\r\n",
        reply.status,
        reason(reply.status),
        reply.content_type,
        reply.body.len()
    )?;
    if !head_only {
        stream.write_all(&reply.body)?;
    }
    stream.flush()
}

/// Serves `listener` until it fails: every connection gets one reply from `answer` (given the
/// parsed request), or the parser's error, under the bounds of this module.
pub fn serve<F>(listener: TcpListener, answer: F) -> std::io::Result<()>
where
    F: Fn(&Request) -> Reply + Send + Sync + 'static,
{
    let answer = Arc::new(answer);
    let open = Arc::new(AtomicUsize::new(0));
    for stream in listener.incoming() {
        let Ok(mut stream) = stream else {
            // A failed accept (out of descriptors): let the others finish first.
            std::thread::sleep(Duration::from_millis(50));
            continue;
        };
        let _ = stream.set_read_timeout(Some(TIMEOUT));
        let _ = stream.set_write_timeout(Some(TIMEOUT));
        if open.fetch_add(1, Ordering::SeqCst) >= MAX_CONNECTIONS {
            open.fetch_sub(1, Ordering::SeqCst);
            let busy = text(
                503,
                format!("more than {MAX_CONNECTIONS} connections at once"),
            );
            let _ = send(&mut stream, &busy, false);
            continue;
        }
        let (answer, open_count) = (Arc::clone(&answer), Arc::clone(&open));
        let spawned = std::thread::Builder::new()
            .name("viewer connection".into())
            .stack_size(256 * 1024)
            .spawn(move || {
                let reply = match read_head(&mut stream).and_then(|head| parse_head(&head)) {
                    Ok(request) => {
                        let reply = answer(&request);
                        let _ = send(&mut stream, &reply, request.method == "HEAD");
                        None
                    }
                    Err(reply) => Some(reply),
                };
                if let Some(reply) = reply {
                    let _ = send(&mut stream, &reply, false);
                }
                open_count.fetch_sub(1, Ordering::SeqCst);
            });
        if spawned.is_err() {
            open.fetch_sub(1, Ordering::SeqCst);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_head_is_parsed_and_what_is_not_http_is_a_400() {
        let request =
            parse_head(b"GET /clip.glb?x=1 HTTP/1.1\r\nHost: 127.0.0.1:80\r\nAccept: */*\r\n\r\n")
                .unwrap();
        assert_eq!(request.method, "GET");
        assert_eq!(request.url, "/clip.glb?x=1");
        assert_eq!(request.host.as_deref(), Some("127.0.0.1:80"));
        assert_eq!(parse_head(b"GET / HTTP/1.0\n\n").unwrap().host, None);
        for bad in [
            &b"GARBAGE\r\n\r\n"[..],
            b"get / HTTP/1.1\r\n\r\n",
            b"GET / HTTP/2\r\n\r\n",
            b"GET  / HTTP/1.1\r\n\r\n",
            b"GET / HTTP/1.1\r\nNoColon\r\n\r\n",
            b"GET / HTTP/1.1\r\nHost: a\r\nHost: b\r\n\r\n",
            b"\xff\xfe / HTTP/1.1\r\n\r\n",
        ] {
            assert_eq!(parse_head(bad).unwrap_err().status, 400, "{bad:?}");
        }
        let long = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(MAX_HEAD_BYTES));
        assert_eq!(parse_head(long.as_bytes()).unwrap_err().status, 431);
    }

    fn exchange(port: u16, bytes: &[u8]) -> String {
        let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_secs(30)))
            .unwrap();
        let _ = stream.write_all(bytes);
        let mut reply = Vec::new();
        let _ = stream.read_to_end(&mut reply);
        String::from_utf8_lossy(&reply).into_owned()
    }

    #[test]
    fn the_server_bounds_heads_and_connections_and_keeps_answering() {
        let listener = TcpListener::bind(("127.0.0.1", 0)).unwrap();
        let port = listener.local_addr().unwrap().port();
        std::thread::spawn(move || {
            serve(listener, |request| {
                text(200, format!("{} {}", request.method, request.url))
            })
        });
        let ok = exchange(port, b"GET /x HTTP/1.1\r\nHost: h\r\n\r\n");
        assert!(
            ok.starts_with("HTTP/1.1 200") && ok.ends_with("GET /x"),
            "{ok}"
        );
        let head = exchange(port, b"HEAD /x HTTP/1.1\r\n\r\n");
        assert!(
            head.starts_with("HTTP/1.1 200") && head.ends_with("\r\n\r\n"),
            "{head}"
        );
        // A request line without end: answered 431 after the bound, not read into memory.
        let mut endless = TcpStream::connect(("127.0.0.1", port)).unwrap();
        let chunk = vec![b'a'; 64 * 1024];
        let mut sent = 0usize;
        endless
            .set_write_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        while sent < 64 << 20 {
            match endless.write(&chunk) {
                Ok(n) => sent += n,
                Err(_) => break,
            }
        }
        assert!(sent < 64 << 20, "the server kept reading {sent} bytes");
        // Connections that send nothing: beyond the bound they get 503 at once, and the server
        // still answers once they are gone.
        let idle: Vec<TcpStream> = (0..MAX_CONNECTIONS)
            .map(|_| TcpStream::connect(("127.0.0.1", port)).unwrap())
            .collect();
        std::thread::sleep(Duration::from_millis(200));
        let busy = exchange(port, b"GET /x HTTP/1.1\r\n\r\n");
        assert!(busy.starts_with("HTTP/1.1 503"), "{busy}");
        drop(idle);
        let mut answered = false;
        for _ in 0..50 {
            std::thread::sleep(Duration::from_millis(100));
            if exchange(port, b"GET /y HTTP/1.1\r\n\r\n").ends_with("GET /y") {
                answered = true;
                break;
            }
        }
        assert!(answered, "the server stopped answering");
    }
}
