//! A fault-injecting TCP proxy for the service tests, in the manner of Toxiproxy: it
//! forwards every connection it accepts to one upstream address and can, on command, add a
//! one-way delay, cap the bandwidth, or cut the link silently.
//!
//! A silent cut keeps every socket open and swallows what arrives in either direction, as
//! a dead route or a frozen host does: no reset, no FIN, so only timeouts can tell.
//! Connections open at the cut stay swallowed for good (their bytes are lost, as across a
//! real partition); connections made after `heal` are forwarded again. Delay and cap apply
//! to every connection, old and new, each direction on its own, as a slow link does.
//! Everything listens on 127.0.0.1 and ends with the proxy.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

#[derive(Default)]
struct Faults {
    /// New connections are swallowed while set.
    cut: AtomicBool,
    /// Bumped at each cut: a connection made before the newest cut is swallowed.
    cuts: AtomicU64,
    /// Added to every chunk on its way through, in microseconds.
    delay_us: AtomicU64,
    /// Bytes a second that each direction of each connection carries; 0 is no cap.
    bytes_per_sec: AtomicU64,
    /// Bytes delivered to the upstream, and back to the clients.
    to_upstream: AtomicU64,
    to_clients: AtomicU64,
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

    /// Every byte arrives `delay` after it left, in each direction.
    pub fn delay(&self, delay: Duration) {
        self.faults
            .delay_us
            .store(delay.as_micros() as u64, Ordering::SeqCst);
    }

    /// Each direction of each connection carries at most `bytes_per_sec`; 0 lifts the cap.
    pub fn cap(&self, bytes_per_sec: u64) {
        self.faults
            .bytes_per_sec
            .store(bytes_per_sec, Ordering::SeqCst);
    }

    /// Bytes delivered so far: (to the upstream, back to the clients).
    pub fn bytes(&self) -> (u64, u64) {
        (
            self.faults.to_upstream.load(Ordering::SeqCst),
            self.faults.to_clients.load(Ordering::SeqCst),
        )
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
            client.set_nodelay(true).ok();
            server.set_nodelay(true).ok();
            let (client_read, client_write) = client.into_split();
            let (server_read, server_write) = server.into_split();
            tokio::join!(
                pipe(
                    client_read,
                    server_write,
                    &faults,
                    born,
                    &faults.to_upstream
                ),
                pipe(server_read, client_write, &faults, born, &faults.to_clients),
            );
        });
    }
}

/// Carries `from` to `to` through the link's faults while the connection lives (no cut
/// since it was made at cut count `born`); after a cut reads and drops everything. The
/// reader hands chunks stamped with their arrival to the writer through a short queue, so
/// a delay holds bytes in flight without stopping the reading, while a cap slows the
/// writer and, through the full queue, the sender.
async fn pipe(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    faults: &Faults,
    born: u64,
    delivered: &AtomicU64,
) {
    let alive = || faults.cuts.load(Ordering::SeqCst) == born;
    let (chunks, mut arriving) = tokio::sync::mpsc::channel::<(Instant, Vec<u8>)>(16);
    let read = async move {
        let mut buf = vec![0u8; 16 * 1024];
        loop {
            match from.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    if chunks
                        .send((Instant::now(), buf[..n].to_vec()))
                        .await
                        .is_err()
                    {
                        break;
                    }
                }
            }
        }
    };
    let write = async move {
        let mut link_free_at = Instant::now();
        while let Some((arrived, chunk)) = arriving.recv().await {
            let delay = Duration::from_micros(faults.delay_us.load(Ordering::SeqCst));
            tokio::time::sleep_until((arrived + delay).into()).await;
            if !alive() {
                continue;
            }
            if to.write_all(&chunk).await.is_err() {
                break;
            }
            delivered.fetch_add(chunk.len() as u64, Ordering::SeqCst);
            let rate = faults.bytes_per_sec.load(Ordering::SeqCst);
            if rate > 0 {
                let busy = Duration::from_secs_f64(chunk.len() as f64 / rate as f64);
                link_free_at = link_free_at.max(Instant::now()) + busy;
                tokio::time::sleep_until(link_free_at.into()).await;
            }
        }
        // The peer closed its side: pass that on only while the link lives.
        if alive() {
            to.shutdown().await.ok();
        } else {
            std::future::pending::<()>().await;
        }
    };
    tokio::join!(read, write);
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
