//! The bound listener and its accept loop: one thread per connection, one
//! inference worker.

use crate::codec;
use crate::health;
use crate::protocol::ServedPolicy;
use crate::server::config::{
    Ctx, Queue, ServeConfig, ServeError, ServeStats, ShutdownHandle, POLL,
};
use crate::server::connection::handle_connection;
use crate::server::worker::{worker, Job};
use std::io;
use std::net::{SocketAddr, TcpListener, ToSocketAddrs};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::thread;
use std::time::Duration;

/// A bound server; bind first to learn the port when `port == 0`.
pub struct Server {
    listener: TcpListener,
    local_addr: SocketAddr,
    config: ServeConfig,
}

/// Bind and serve until `shutdown` is triggered. Blocking.
pub fn serve<P: ServedPolicy>(
    policy: P,
    config: ServeConfig,
    shutdown: ShutdownHandle,
) -> Result<ServeStats, ServeError> {
    Server::bind(config)?.run(policy, &shutdown)
}

impl Server {
    pub fn bind(config: ServeConfig) -> Result<Server, ServeError> {
        config.validate()?;
        let addr = format!("{}:{}", config.host, config.port);
        let bind_err = |source| ServeError::Bind {
            addr: addr.clone(),
            source,
        };
        let addrs: Vec<SocketAddr> = addr.to_socket_addrs().map_err(bind_err)?.collect();
        let listener = TcpListener::bind(&addrs[..]).map_err(bind_err)?;
        let local_addr = listener.local_addr()?;
        Ok(Server {
            listener,
            local_addr,
            config,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Serve until `shutdown` is triggered; returns after every connection
    /// thread and the worker have finished.
    pub fn run<P: ServedPolicy>(
        self,
        mut policy: P,
        shutdown: &ShutdownHandle,
    ) -> Result<ServeStats, ServeError> {
        let metadata = codec::encode(&policy.metadata().to_value())
            .map_err(|e| ServeError::Metadata(e.to_string()))?;
        self.listener.set_nonblocking(true)?;
        let stats = ServeStats::default();
        let active = AtomicUsize::new(0);
        let queue = Queue::new(self.config.max_pending_requests);
        let ctx = Ctx {
            config: &self.config,
            metadata: &metadata,
            shutdown,
            stats: &stats,
            queue: &queue,
        };
        log::info!("vla-server listening on ws://{}", self.local_addr);

        thread::scope(|scope| {
            let (jobs_tx, jobs_rx) = mpsc::channel::<Job>();
            let policy = &mut policy;
            thread::Builder::new()
                .name("vla-infer".into())
                .spawn_scoped(scope, move || worker(policy, jobs_rx, shutdown))?;

            while !shutdown.is_triggered() {
                let (mut stream, peer) = match self.listener.accept() {
                    Ok(c) => c,
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                        thread::sleep(Duration::from_millis(10));
                        continue;
                    }
                    Err(e) => {
                        // e.g. EMFILE: back off instead of spinning
                        log::warn!("accept failed: {e}");
                        thread::sleep(POLL);
                        continue;
                    }
                };
                if stream.set_nonblocking(false).is_err() {
                    continue;
                }
                if active.load(Ordering::SeqCst) >= self.config.max_connections {
                    log::warn!(
                        "refusing {peer}: {} connections open",
                        self.config.max_connections
                    );
                    health::respond(
                        &mut stream,
                        "503 Service Unavailable",
                        "too many connections\n",
                    );
                    continue;
                }
                active.fetch_add(1, Ordering::SeqCst);
                let jobs = jobs_tx.clone();
                let (ctx, active) = (&ctx, &active);
                let spawned = thread::Builder::new()
                    .name(format!("vla-conn-{peer}"))
                    .spawn_scoped(scope, move || {
                        handle_connection(stream, peer, ctx, &jobs);
                        active.fetch_sub(1, Ordering::SeqCst);
                    });
                if let Err(e) = spawned {
                    log::warn!("cannot spawn a thread for {peer}: {e}");
                    active.fetch_sub(1, Ordering::SeqCst);
                }
            }
            log::info!("vla-server shutting down");
            Ok::<(), ServeError>(())
        })?;
        Ok(stats)
    }
}
