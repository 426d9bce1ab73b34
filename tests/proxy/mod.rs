//! A fault-injecting TCP proxy for the service tests, in the manner of Toxiproxy: it
//! forwards every connection it accepts to one upstream address, and on command cuts the
//! link silently. A silent cut keeps every socket open and swallows what arrives in either
//! direction, as a dead route or a frozen host does: no reset, no FIN, so only timeouts can
//! tell. Connections open at the cut stay swallowed for good (their bytes are lost, as
//! across a real partition); connections made after `heal` are forwarded again.
//! Everything listens on 127.0.0.1 and ends with the proxy.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

#[derive(Default)]
struct Faults {
    /// New connections are swallowed while set.
    cut: AtomicBool,
    /// Bumped at each cut: a connection made before the newest cut is swallowed.
    cuts: AtomicU64,
}

pub struct FaultProxy {
    addr: SocketAddr,
    faults: Arc<Faults>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FaultProxy {
    /// A proxy in front of `upstream` (`host:port`), forwarding until cut.
    pub fn start(upstream: &str) -> FaultProxy {
        let upstream: SocketAddr = upstream.parse().expect("an upstream host:port");
        let faults = Arc::new(Faults::default());
        let (stop, stopped) = tokio::sync::oneshot::channel();
        let (ready, addr) = std::sync::mpsc::channel();
        let shared = faults.clone();
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("a runtime for the proxy");
            rt.block_on(async move {
                let listener = TcpListener::bind("127.0.0.1:0").await.expect("a free port");
                ready.send(listener.local_addr().expect("its address")).ok();
                tokio::select! {
                    _ = stopped => {}
                    _ = accept_loop(listener, upstream, shared) => {}
                }
            });
        });
        FaultProxy {
            addr: addr.recv().expect("the proxy started"),
            faults,
            stop: Some(stop),
            thread: Some(thread),
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// From now on nothing gets through, on old connections or new ones.
    pub fn cut(&self) {
        self.faults.cuts.fetch_add(1, Ordering::SeqCst);
        self.faults.cut.store(true, Ordering::SeqCst);
    }

    /// New connections get through again; those open at the cut stay dead.
    pub fn heal(&self) {
        self.faults.cut.store(false, Ordering::SeqCst);
    }
}

impl Drop for FaultProxy {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            stop.send(()).ok();
        }
        if let Some(thread) = self.thread.take() {
            thread.join().ok();
        }
    }
}

async fn accept_loop(listener: TcpListener, upstream: SocketAddr, faults: Arc<Faults>) {
    while let Ok((client, _)) = listener.accept().await {
        let faults = faults.clone();
        tokio::spawn(async move {
            let born = faults.cuts.load(Ordering::SeqCst);
            if faults.cut.load(Ordering::SeqCst) {
                // Accepted by the proxy's socket, never answered.
                swallow(client).await;
                return;
            }
            let Ok(server) = TcpStream::connect(upstream).await else {
                return;
            };
            let (client_read, client_write) = client.into_split();
            let (server_read, server_write) = server.into_split();
            let alive = {
                let faults = faults.clone();
                move || faults.cuts.load(Ordering::SeqCst) == born
            };
            tokio::join!(
                pipe(client_read, server_write, alive.clone()),
                pipe(server_read, client_write, alive),
            );
        });
    }
}

/// Copies `from` to `to` while `alive()`; after that reads and drops everything.
async fn pipe(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    alive: impl Fn() -> bool,
) {
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        if alive() && to.write_all(&buf[..n]).await.is_err() {
            break;
        }
    }
    // The peer closed its side: pass that on only while the link lives.
    if alive() {
        to.shutdown().await.ok();
    } else {
        std::future::pending::<()>().await;
    }
}

async fn swallow(mut socket: TcpStream) {
    let mut buf = vec![0u8; 64 * 1024];
    while let Ok(n) = socket.read(&mut buf).await {
        if n == 0 {
            // Keep the socket open: a silent link never closes.
            std::future::pending::<()>().await;
        }
    }
}
