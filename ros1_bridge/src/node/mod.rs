//! A native ROS 1 node: the master and slave XML-RPC APIs over our own small HTTP, and TCPROS
//! topics and services over [`crate::wire`] — no ROS installation, no async runtime.
//!
//! [`Ros1Node::start`] binds an XML-RPC (slave API) server and a TCPROS server, waits for the
//! master (retrying, and saying so), and watches it afterwards: when the master goes away the
//! node says so, and when it is back (or was restarted: its pid changed) every publisher,
//! subscription and service is registered again. Subscriptions connect to each publisher the
//! master names (and to those `publisherUpdate` announces later), check the type's md5sum in
//! the connection header, and deliver raw messages on one channel ([`Incoming`]); a malformed
//! header or frame, or a wrong md5sum, is counted in [`NodeStats`], logged, and that connection
//! dropped — never a panic. A connection that closes while its publisher is still registered
//! is dialled again: every `resync_period` the watchdog asks the master for each topic's
//! publishers and reconnects to those it is not connected to, except publishers that broke the
//! protocol (those get another chance only after the master stopped listing them, e.g. when
//! they restarted). Publishers keep a bounded queue per subscriber (a slow subscriber
//! loses messages, counted, instead of stalling the caller) and latch when asked.
//!
//! Threads: one accept loop per server, one per connection, one watchdog. Each server runs at
//! most [`NodeConfig::max_connections`] connections at once; a connection over the limit is
//! closed as soon as it is accepted and counted in [`NodeStats::connections_refused`], so a
//! peer that opens connections and never speaks cannot exhaust the node's threads. Subscriber
//! connections the node dials (one per publisher the master or a `publisherUpdate` names) are
//! bounded the same way, per topic.

pub mod http;
pub mod tcpros;
pub mod xmlrpc;

use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};
use std::marker::PhantomData;
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::wire::RosMessage;
use tcpros::TcprosError;
use xmlrpc::Value;

/// Extra attempts of a master call after a transport failure (see `Inner::master_call`).
const MASTER_CALL_RETRIES: u32 = 2;

/// Messages queued per subscriber connection before new ones are dropped.
pub const SUBSCRIBER_QUEUE: usize = 256;

/// Default for [`NodeConfig::max_connections`].
pub const DEFAULT_MAX_CONNECTIONS: usize = 128;

/// How a node finds the master and presents itself.
#[derive(Debug, Clone)]
pub struct NodeConfig {
    /// Fully resolved node name (`/umbrella`).
    pub name: String,
    /// The master's XML-RPC URI (`http://localhost:11311/`).
    pub master_uri: String,
    /// Host name or address put in this node's URIs (`ROS_HOSTNAME`, `ROS_IP`).
    pub host: String,
    /// How long [`Ros1Node::start`] waits for the master.
    pub master_timeout: Duration,
    /// Period of the master watchdog (and of retries at start).
    pub watchdog_period: Duration,
    /// XML-RPC call timeout.
    pub call_timeout: Duration,
    /// Largest message frame accepted from a publisher.
    pub max_frame: usize,
    /// How often the watchdog redials registered publishers whose connection closed.
    pub resync_period: Duration,
    /// Connections served at once by each server (XML-RPC, TCPROS), and publisher connections
    /// per subscribed topic; more are refused (closed) and counted.
    pub max_connections: usize,
}

impl NodeConfig {
    /// A node named `name` (`umbrella` or `/ns/umbrella`), with the master from
    /// `$ROS_MASTER_URI` (default `http://localhost:11311/`) and the host from `$ROS_HOSTNAME`
    /// or `$ROS_IP` (default `127.0.0.1`).
    pub fn from_env(name: &str) -> NodeConfig {
        let env = |k: &str| std::env::var(k).ok().filter(|v| !v.trim().is_empty());
        NodeConfig {
            name: if name.starts_with('/') {
                name.to_string()
            } else {
                format!("/{name}")
            },
            master_uri: env("ROS_MASTER_URI").unwrap_or_else(|| "http://localhost:11311/".into()),
            host: env("ROS_HOSTNAME")
                .or_else(|| env("ROS_IP"))
                .unwrap_or_else(|| "127.0.0.1".into()),
            master_timeout: Duration::from_secs(60),
            watchdog_period: Duration::from_secs(1),
            call_timeout: Duration::from_secs(5),
            max_frame: tcpros::MAX_FRAME,
            resync_period: Duration::from_secs(5),
            max_connections: DEFAULT_MAX_CONNECTIONS,
        }
    }
}

/// What can go wrong in the node.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// A bad name or setting.
    #[error("{0}")]
    Config(String),
    /// A socket could not be bound.
    #[error("cannot bind {what} on {host}: {source}")]
    Bind {
        /// Which server.
        what: &'static str,
        /// Host.
        host: String,
        /// Why.
        source: std::io::Error,
    },
    /// The master could not be reached in time.
    #[error("ROS master at {uri} not reachable after {waited:.0} s: {last}")]
    MasterDown {
        /// Master URI.
        uri: String,
        /// Seconds waited.
        waited: f64,
        /// The last error.
        last: String,
    },
    /// An XML-RPC call failed.
    #[error("{method} on {uri}: {message}")]
    Call {
        /// Method.
        method: String,
        /// Peer.
        uri: String,
        /// What happened.
        message: String,
    },
}

/// Counters of a node (all connections, since start).
#[derive(Debug, Default)]
pub struct NodeStats {
    /// Messages received from publishers.
    pub messages_in: AtomicU64,
    /// Messages queued to subscribers.
    pub messages_out: AtomicU64,
    /// Messages dropped because a subscriber's queue was full.
    pub dropped_out: AtomicU64,
    /// Malformed or oversized message frames from publishers (connection dropped).
    pub malformed_frames: AtomicU64,
    /// Malformed connection headers (either direction, services included).
    pub bad_headers: AtomicU64,
    /// Connections refused or dropped for a wrong md5sum or type.
    pub md5_mismatches: AtomicU64,
    /// Publisher connections made.
    pub connections_out: AtomicU64,
    /// Subscriber and service connections accepted.
    pub connections_in: AtomicU64,
    /// Service calls answered.
    pub service_calls: AtomicU64,
    /// Times everything was registered again after the master came back.
    pub reregistrations: AtomicU64,
    /// Publisher connections made again after one closed (the publisher still registered).
    pub redials: AtomicU64,
    /// Failed XML-RPC calls to the master.
    pub master_errors: AtomicU64,
    /// Connections closed unserved because [`NodeConfig::max_connections`] were open (accepted
    /// ones, and publishers not dialled for a topic already at the limit).
    pub connections_refused: AtomicU64,
}

/// A snapshot of [`NodeStats`].
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct NodeStatsSnapshot {
    /// See [`NodeStats::messages_in`].
    pub messages_in: u64,
    /// See [`NodeStats::messages_out`].
    pub messages_out: u64,
    /// See [`NodeStats::dropped_out`].
    pub dropped_out: u64,
    /// See [`NodeStats::malformed_frames`].
    pub malformed_frames: u64,
    /// See [`NodeStats::bad_headers`].
    pub bad_headers: u64,
    /// See [`NodeStats::md5_mismatches`].
    pub md5_mismatches: u64,
    /// See [`NodeStats::connections_out`].
    pub connections_out: u64,
    /// See [`NodeStats::connections_in`].
    pub connections_in: u64,
    /// See [`NodeStats::service_calls`].
    pub service_calls: u64,
    /// See [`NodeStats::reregistrations`].
    pub reregistrations: u64,
    /// See [`NodeStats::redials`].
    pub redials: u64,
    /// See [`NodeStats::master_errors`].
    pub master_errors: u64,
    /// See [`NodeStats::connections_refused`].
    pub connections_refused: u64,
}

impl NodeStats {
    fn bump(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// The counters now.
    pub fn snapshot(&self) -> NodeStatsSnapshot {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        NodeStatsSnapshot {
            messages_in: g(&self.messages_in),
            messages_out: g(&self.messages_out),
            dropped_out: g(&self.dropped_out),
            malformed_frames: g(&self.malformed_frames),
            bad_headers: g(&self.bad_headers),
            md5_mismatches: g(&self.md5_mismatches),
            connections_out: g(&self.connections_out),
            connections_in: g(&self.connections_in),
            service_calls: g(&self.service_calls),
            reregistrations: g(&self.reregistrations),
            redials: g(&self.redials),
            master_errors: g(&self.master_errors),
            connections_refused: g(&self.connections_refused),
        }
    }
}

/// One message received on a subscribed topic.
#[derive(Debug, Clone)]
pub struct Incoming {
    /// Topic (resolved).
    pub topic: String,
    /// The serialized message.
    pub data: Vec<u8>,
    /// The publisher's caller id.
    pub publisher: String,
    /// When it arrived.
    pub received: Instant,
}

/// Where log lines go.
pub type Logger = Arc<dyn Fn(&str) + Send + Sync>;

/// A service handler: request bytes in, response bytes or an error message out.
pub type ServiceHandler = Arc<dyn Fn(&[u8]) -> Result<Vec<u8>, String> + Send + Sync>;

/// A message type as TCPROS headers name it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeInfo {
    /// `pkg/Type`.
    pub msg_type: String,
    /// md5sum.
    pub md5: String,
    /// Full definition.
    pub definition: String,
}

impl TypeInfo {
    /// The type of message `M`.
    pub fn of<M: RosMessage>() -> TypeInfo {
        TypeInfo {
            msg_type: M::TYPE.into(),
            md5: M::MD5.into(),
            definition: M::DEFINITION.into(),
        }
    }
}

struct PubEntry {
    info: TypeInfo,
    latch: bool,
    last: Option<Arc<Vec<u8>>>,
    subscribers: Vec<(String, SyncSender<Arc<Vec<u8>>>)>,
}

struct SubEntry {
    info: TypeInfo,
    /// Publishers with a connection (or one being made).
    connected: BTreeSet<String>,
    /// Publishers whose connection broke the protocol: not dialled while the master keeps
    /// listing them.
    refused: BTreeSet<String>,
    /// Publishers this node had a TCPROS connection to (a later one is a redial).
    dialled: BTreeSet<String>,
}

struct SrvEntry {
    srv_type: String,
    md5: String,
    request_type: String,
    response_type: String,
    handler: ServiceHandler,
}

struct Inner {
    cfg: NodeConfig,
    xmlrpc_uri: String,
    tcpros_port: u16,
    pubs: Mutex<BTreeMap<String, PubEntry>>,
    subs: Mutex<BTreeMap<String, SubEntry>>,
    srvs: Mutex<BTreeMap<String, SrvEntry>>,
    tx: Mutex<Sender<Incoming>>,
    stats: NodeStats,
    log: Logger,
    shutdown: AtomicBool,
    master_up: AtomicBool,
    master_pid: Mutex<Option<i32>>,
    /// Open TCPROS connections (clones), closed by [`Ros1Node::shutdown`].
    conns: Mutex<BTreeMap<u64, TcpStream>>,
    next_conn: AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running ROS 1 node. Dropping the last handle unregisters everything from the master.
#[derive(Clone)]
pub struct Ros1Node {
    inner: Arc<Inner>,
}

/// A typed publisher on one topic.
pub struct Publisher<M> {
    inner: Arc<Inner>,
    topic: String,
    _m: PhantomData<fn(&M)>,
}

impl<M> Clone for Publisher<M> {
    fn clone(&self) -> Self {
        Publisher {
            inner: self.inner.clone(),
            topic: self.topic.clone(),
            _m: PhantomData,
        }
    }
}

impl<M: RosMessage> Publisher<M> {
    /// The topic.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Sends `msg` to every connected subscriber (and keeps it for late joiners when latched).
    pub fn publish(&self, msg: &M) {
        let frame = Arc::new(tcpros::frame(&msg.serialize()));
        let mut pubs = lock(&self.inner.pubs);
        let Some(e) = pubs.get_mut(&self.topic) else {
            return;
        };
        if e.latch {
            e.last = Some(frame.clone());
        }
        let stats = &self.inner.stats;
        e.subscribers
            .retain(|(_, tx)| match tx.try_send(frame.clone()) {
                Ok(()) => {
                    NodeStats::bump(&stats.messages_out);
                    true
                }
                Err(TrySendError::Full(_)) => {
                    NodeStats::bump(&stats.dropped_out);
                    true
                }
                Err(TrySendError::Disconnected(_)) => false,
            });
    }

    /// Subscribers connected now.
    pub fn subscriber_count(&self) -> usize {
        lock(&self.inner.pubs)
            .get(&self.topic)
            .map_or(0, |e| e.subscribers.len())
    }
}

/// Resolves a name against node `node` (`~x` → `/node/x`, `x` → `/x`, `/x` stays).
pub fn resolve_name(node: &str, name: &str) -> Result<String, NodeError> {
    let bad = || NodeError::Config(format!("`{name}` is not a valid ROS name"));
    let out = if let Some(p) = name.strip_prefix('~') {
        format!(
            "{}/{}",
            node.trim_end_matches('/'),
            p.trim_start_matches('/')
        )
    } else if name.starts_with('/') {
        name.to_string()
    } else {
        format!("/{name}")
    };
    let valid = out.len() > 1
        && !out.contains("//")
        && out[1..].split('/').all(|seg| {
            !seg.is_empty()
                && seg
                    .chars()
                    .next()
                    .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && seg.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        });
    if valid { Ok(out) } else { Err(bad()) }
}

impl Ros1Node {
    /// Starts the node: binds its servers, waits for the master (retrying every
    /// `watchdog_period`, logging while it waits) and starts the watchdog. Messages on
    /// subscribed topics arrive on the returned receiver.
    pub fn start(
        cfg: NodeConfig,
        log: Logger,
    ) -> Result<(Ros1Node, Receiver<Incoming>), NodeError> {
        resolve_name("/", &cfg.name)?;
        http::split_uri(&cfg.master_uri)
            .map_err(|e| NodeError::Config(format!("ROS master URI: {e}")))?;
        let bind_host = if cfg.host.parse::<std::net::IpAddr>().is_ok() {
            cfg.host.clone()
        } else {
            "0.0.0.0".to_string()
        };
        let bind = |what| {
            http::bind(&bind_host).map_err(|source| NodeError::Bind {
                what,
                host: bind_host.clone(),
                source,
            })
        };
        let xl = bind("the XML-RPC server")?;
        let tl = bind("the TCPROS server")?;
        let port = |l: &TcpListener| l.local_addr().map(|a| a.port()).unwrap_or(0);
        let (tx, rx) = mpsc::channel();
        let inner = Arc::new(Inner {
            xmlrpc_uri: format!("http://{}:{}/", cfg.host, port(&xl)),
            tcpros_port: port(&tl),
            cfg,
            pubs: Mutex::new(BTreeMap::new()),
            subs: Mutex::new(BTreeMap::new()),
            srvs: Mutex::new(BTreeMap::new()),
            tx: Mutex::new(tx),
            stats: NodeStats::default(),
            log,
            shutdown: AtomicBool::new(false),
            master_up: AtomicBool::new(false),
            master_pid: Mutex::new(None),
            conns: Mutex::new(BTreeMap::new()),
            next_conn: AtomicU64::new(0),
        });
        spawn_accept(inner.clone(), xl, "XML-RPC server", |inner, s| {
            let i = inner.clone();
            let _ = http::serve_one(s, &move |body| slave_api(&i, body));
        });
        spawn_accept(inner.clone(), tl, "TCPROS server", handle_tcpros);
        let node = Ros1Node { inner };
        node.wait_for_master()?;
        let weak = Arc::downgrade(&node.inner);
        std::thread::spawn(move || watchdog(weak));
        Ok((node, rx))
    }

    fn wait_for_master(&self) -> Result<(), NodeError> {
        let start = Instant::now();
        let mut said = None::<Instant>;
        loop {
            match self
                .inner
                .master_call("getPid", vec![self.inner.cfg.name.clone().into()])
            {
                Ok(v) => {
                    *lock(&self.inner.master_pid) = v.as_int();
                    self.inner.master_up.store(true, Ordering::Relaxed);
                    if said.is_some() {
                        self.inner.say(&format!(
                            "ROS master at {} is up",
                            self.inner.cfg.master_uri
                        ));
                    }
                    return Ok(());
                }
                Err(e) => {
                    let waited = start.elapsed();
                    if waited >= self.inner.cfg.master_timeout {
                        return Err(NodeError::MasterDown {
                            uri: self.inner.cfg.master_uri.clone(),
                            waited: waited.as_secs_f64(),
                            last: e.to_string(),
                        });
                    }
                    if said.is_none_or(|t| t.elapsed() >= Duration::from_secs(10)) {
                        self.inner.say(&format!(
                            "ROS master at {} is not reachable ({e}); retrying every {:.1} s \
                             for up to {:.0} s",
                            self.inner.cfg.master_uri,
                            self.inner.cfg.watchdog_period.as_secs_f64(),
                            self.inner.cfg.master_timeout.as_secs_f64()
                        ));
                        said = Some(Instant::now());
                    }
                    std::thread::sleep(self.inner.cfg.watchdog_period);
                }
            }
        }
    }

    /// The node's name.
    pub fn name(&self) -> &str {
        &self.inner.cfg.name
    }

    /// The node's slave API URI.
    pub fn uri(&self) -> &str {
        &self.inner.xmlrpc_uri
    }

    /// The master URI.
    pub fn master_uri(&self) -> &str {
        &self.inner.cfg.master_uri
    }

    /// Whether the master answered the last watchdog call.
    pub fn master_up(&self) -> bool {
        self.inner.master_up.load(Ordering::Relaxed)
    }

    /// Counters.
    pub fn stats(&self) -> NodeStatsSnapshot {
        self.inner.stats.snapshot()
    }

    /// Resolves `name` against this node (`~x` is private).
    pub fn resolve(&self, name: &str) -> Result<String, NodeError> {
        resolve_name(&self.inner.cfg.name, name)
    }

    /// Advertises `topic` with type `M`; `latch` keeps the last message for late subscribers.
    pub fn advertise<M: RosMessage>(
        &self,
        topic: &str,
        latch: bool,
    ) -> Result<Publisher<M>, NodeError> {
        let topic = self.resolve(topic)?;
        let info = TypeInfo {
            msg_type: M::TYPE.into(),
            md5: M::MD5.into(),
            definition: M::DEFINITION.into(),
        };
        {
            let mut pubs = lock(&self.inner.pubs);
            if let Some(e) = pubs.get(&topic) {
                if e.info.msg_type != M::TYPE {
                    return Err(NodeError::Config(format!(
                        "{topic} is already advertised as {}",
                        e.info.msg_type
                    )));
                }
            } else {
                pubs.insert(
                    topic.clone(),
                    PubEntry {
                        info,
                        latch,
                        last: None,
                        subscribers: Vec::new(),
                    },
                );
            }
        }
        self.inner.register_publisher(&topic, M::TYPE)?;
        Ok(Publisher {
            inner: self.inner.clone(),
            topic,
            _m: PhantomData,
        })
    }

    /// Subscribes to `topic` with type `M`; messages arrive on the receiver from
    /// [`Ros1Node::start`], tagged with the resolved topic.
    pub fn subscribe<M: RosMessage>(&self, topic: &str) -> Result<String, NodeError> {
        self.subscribe_raw(topic, M::TYPE, M::MD5, M::DEFINITION)
    }

    /// Subscribes with an explicit type name, md5sum and definition.
    pub fn subscribe_raw(
        &self,
        topic: &str,
        msg_type: &str,
        md5: &str,
        definition: &str,
    ) -> Result<String, NodeError> {
        let topic = self.resolve(topic)?;
        lock(&self.inner.subs)
            .entry(topic.clone())
            .or_insert_with(|| SubEntry {
                info: TypeInfo {
                    msg_type: msg_type.into(),
                    md5: md5.into(),
                    definition: definition.into(),
                },
                connected: BTreeSet::new(),
                refused: BTreeSet::new(),
                dialled: BTreeSet::new(),
            });
        self.inner.register_subscriber(&topic)?;
        Ok(topic)
    }

    /// Offers service `name` of type `srv_type` (md5sum `md5`; request and response message
    /// types `srv_type + "Request"`/`"Response"`).
    pub fn advertise_service(
        &self,
        name: &str,
        srv_type: &str,
        md5: &str,
        handler: ServiceHandler,
    ) -> Result<String, NodeError> {
        let name = self.resolve(name)?;
        lock(&self.inner.srvs).insert(
            name.clone(),
            SrvEntry {
                srv_type: srv_type.into(),
                md5: md5.into(),
                request_type: format!("{srv_type}Request"),
                response_type: format!("{srv_type}Response"),
                handler,
            },
        );
        self.inner.register_service(&name)?;
        Ok(name)
    }

    /// A parameter from the parameter server (`~x` is the node's private one); `None` when it
    /// is not set.
    pub fn get_param(&self, key: &str) -> Result<Option<Value>, NodeError> {
        let key = self.resolve(key)?;
        let r = self.inner.master_raw(
            "getParam",
            vec![self.inner.cfg.name.clone().into(), key.into()],
        )?;
        Ok(match r {
            (1, _, v) => Some(v),
            _ => None,
        })
    }

    /// Unregisters everything from the master and closes every connection.
    pub fn shutdown(&self) {
        if self.inner.shutdown.swap(true, Ordering::Relaxed) {
            return;
        }
        self.inner.unregister_all();
        for (_, s) in std::mem::take(&mut *lock(&self.inner.conns)) {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
        // Publisher-side connections end when their queues close.
        for e in lock(&self.inner.pubs).values_mut() {
            e.subscribers.clear();
        }
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        if !self.shutdown.swap(true, Ordering::Relaxed) {
            self.unregister_all();
        }
    }
}

/// Counts the connections one server is running; a slot is held while its [`Slot`] lives.
#[derive(Debug, Default)]
struct ConnectionLimit {
    active: std::sync::atomic::AtomicUsize,
}

/// One running connection of a server (released when dropped).
struct Slot(Arc<ConnectionLimit>);

impl ConnectionLimit {
    fn try_acquire(self: &Arc<Self>, max: usize) -> Option<Slot> {
        let mut n = self.active.load(Ordering::Relaxed);
        loop {
            if n >= max {
                return None;
            }
            match self
                .active
                .compare_exchange_weak(n, n + 1, Ordering::AcqRel, Ordering::Relaxed)
            {
                Ok(_) => return Some(Slot(self.clone())),
                Err(now) => n = now,
            }
        }
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.active.fetch_sub(1, Ordering::AcqRel);
    }
}

fn spawn_accept(
    inner: Arc<Inner>,
    l: TcpListener,
    what: &'static str,
    f: fn(&Arc<Inner>, TcpStream),
) {
    // The accept loop holds a weak reference so that dropping the node ends it (after the
    // next connection).
    let weak = Arc::downgrade(&inner);
    let max = inner.cfg.max_connections.max(1);
    drop(inner);
    let limit = Arc::new(ConnectionLimit::default());
    std::thread::spawn(move || {
        for s in l.incoming() {
            let Some(inner) = weak.upgrade() else { return };
            if inner.shutdown.load(Ordering::Relaxed) {
                return;
            }
            let s = match s {
                Ok(s) => s,
                Err(_) => {
                    // Out of file descriptors and the like: do not spin.
                    std::thread::sleep(Duration::from_millis(10));
                    continue;
                }
            };
            let Some(slot) = limit.try_acquire(max) else {
                let refused = inner
                    .stats
                    .connections_refused
                    .fetch_add(1, Ordering::Relaxed)
                    + 1;
                if refused.is_power_of_two() {
                    let peer = s.peer_addr().map_or("?".into(), |a| a.to_string());
                    inner.say(&format!(
                        "{what}: refused a connection from {peer}: {max} connections are open \
                         ({refused} refused so far)"
                    ));
                }
                let _ = s.shutdown(std::net::Shutdown::Both);
                continue;
            };
            let spawned = std::thread::Builder::new().spawn(move || {
                let _slot = slot;
                f(&inner, s)
            });
            if spawned.is_err() {
                // No thread for it: the stream and the slot went with the closure.
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    });
}

/// Keeps a clone of `s` for [`Ros1Node::shutdown`] while the guard lives.
struct Tracked<'a> {
    inner: &'a Inner,
    id: Option<u64>,
}

impl<'a> Tracked<'a> {
    fn new(inner: &'a Inner, s: &TcpStream) -> Tracked<'a> {
        let id = s.try_clone().ok().map(|c| {
            let id = inner.next_conn.fetch_add(1, Ordering::Relaxed);
            lock(&inner.conns).insert(id, c);
            id
        });
        Tracked { inner, id }
    }
}

impl Drop for Tracked<'_> {
    fn drop(&mut self) {
        if let Some(id) = self.id {
            lock(&self.inner.conns).remove(&id);
        }
    }
}

fn api_result(code: i32, msg: &str, v: Value) -> Value {
    Value::Array(vec![Value::Int(code), msg.into(), v])
}

impl Inner {
    fn say(&self, msg: &str) {
        (self.log)(msg);
    }

    fn caller(&self) -> Value {
        self.cfg.name.clone().into()
    }

    /// Calls the master; returns (code, status message, value).
    fn master_raw(
        &self,
        method: &str,
        params: Vec<Value>,
    ) -> Result<(i32, String, Value), NodeError> {
        let r = call(&self.cfg.master_uri, method, &params, self.cfg.call_timeout);
        if r.is_err() {
            NodeStats::bump(&self.stats.master_errors);
        }
        r
    }

    /// Calls the master; fails unless the code is 1. A transport failure (a reset or refused
    /// connection, as happens while a master is starting or busy) is retried twice, 200 ms
    /// apart, before it counts.
    fn master_call(&self, method: &str, params: Vec<Value>) -> Result<Value, NodeError> {
        let mut attempt = 0;
        let reply = loop {
            match self.master_raw(method, params.clone()) {
                Err(_) if attempt < MASTER_CALL_RETRIES => {
                    attempt += 1;
                    std::thread::sleep(Duration::from_millis(200));
                }
                r => break r?,
            }
        };
        match reply {
            (1, _, v) => Ok(v),
            (code, msg, _) => Err(NodeError::Call {
                method: method.into(),
                uri: self.cfg.master_uri.clone(),
                message: format!("code {code}: {msg}"),
            }),
        }
    }

    fn register_publisher(&self, topic: &str, msg_type: &str) -> Result<(), NodeError> {
        self.master_call(
            "registerPublisher",
            vec![
                self.caller(),
                topic.into(),
                msg_type.into(),
                self.xmlrpc_uri.clone().into(),
            ],
        )
        .map(|_| ())
    }

    fn register_subscriber(self: &Arc<Inner>, topic: &str) -> Result<(), NodeError> {
        let msg_type = match lock(&self.subs).get(topic) {
            Some(e) => e.info.msg_type.clone(),
            None => return Ok(()),
        };
        let v = self.master_call(
            "registerSubscriber",
            vec![
                self.caller(),
                topic.into(),
                msg_type.into(),
                self.xmlrpc_uri.clone().into(),
            ],
        )?;
        let uris: Vec<String> = v
            .as_array()
            .unwrap_or(&[])
            .iter()
            .filter_map(|u| u.as_str().map(str::to_string))
            .collect();
        self.connect_publishers(topic, &uris);
        Ok(())
    }

    fn register_service(&self, name: &str) -> Result<(), NodeError> {
        self.master_call(
            "registerService",
            vec![
                self.caller(),
                name.into(),
                format!("rosrpc://{}:{}", self.cfg.host, self.tcpros_port).into(),
                self.xmlrpc_uri.clone().into(),
            ],
        )
        .map(|_| ())
    }

    fn unregister_all(&self) {
        let pubs: Vec<String> = lock(&self.pubs).keys().cloned().collect();
        let subs: Vec<String> = lock(&self.subs).keys().cloned().collect();
        let srvs: Vec<String> = lock(&self.srvs).keys().cloned().collect();
        let timeout = Duration::from_millis(500);
        let api = Value::from(self.xmlrpc_uri.clone());
        for t in pubs {
            let _ = call(
                &self.cfg.master_uri,
                "unregisterPublisher",
                &[self.caller(), t.into(), api.clone()],
                timeout,
            );
        }
        for t in subs {
            let _ = call(
                &self.cfg.master_uri,
                "unregisterSubscriber",
                &[self.caller(), t.into(), api.clone()],
                timeout,
            );
        }
        let srv_api = Value::from(format!("rosrpc://{}:{}", self.cfg.host, self.tcpros_port));
        for s in srvs {
            let _ = call(
                &self.cfg.master_uri,
                "unregisterService",
                &[self.caller(), s.into(), srv_api.clone()],
                timeout,
            );
        }
    }

    /// Connects to every publisher in `uris` (the master's current list for `topic`) that has
    /// no connection and has not broken the protocol; a publisher that left the list is
    /// forgiven.
    fn connect_publishers(self: &Arc<Inner>, topic: &str, uris: &[String]) {
        let mut subs = lock(&self.subs);
        let Some(e) = subs.get_mut(topic) else { return };
        e.refused.retain(|u| uris.contains(u));
        let max = self.cfg.max_connections.max(1);
        for uri in uris {
            if e.refused.contains(uri) || e.connected.contains(uri) {
                continue;
            }
            if e.connected.len() >= max {
                let refused = self
                    .stats
                    .connections_refused
                    .fetch_add(1, Ordering::Relaxed)
                    + 1;
                if refused.is_power_of_two() {
                    self.say(&format!(
                        "{topic}: not connecting to publisher {uri}: {max} publisher connections \
                         are open ({refused} refused so far)"
                    ));
                }
                continue;
            }
            if e.connected.insert(uri.clone()) {
                let job = SubscriberJob {
                    topic: topic.to_string(),
                    publisher_uri: uri.clone(),
                    info: e.info.clone(),
                    redial: e.dialled.contains(uri),
                };
                let me = self.clone();
                std::thread::spawn(move || run_subscriber(&me, job));
            }
        }
    }

    /// Asks the master for every subscribed topic's publishers and redials those whose
    /// connection closed.
    fn resync_subscriptions(self: &Arc<Inner>) {
        let topics: Vec<String> = lock(&self.subs).keys().cloned().collect();
        for t in &topics {
            // A failure here is the master's; the next watchdog call notices and says so.
            let _ = self.register_subscriber(t);
        }
    }

    fn reregister_all(self: &Arc<Inner>) -> (usize, usize) {
        let pubs: Vec<(String, String)> = lock(&self.pubs)
            .iter()
            .map(|(t, e)| (t.clone(), e.info.msg_type.clone()))
            .collect();
        let subs: Vec<String> = lock(&self.subs).keys().cloned().collect();
        let srvs: Vec<String> = lock(&self.srvs).keys().cloned().collect();
        let mut errors = Vec::new();
        for (t, ty) in &pubs {
            if let Err(e) = self.register_publisher(t, ty) {
                errors.push(e.to_string());
            }
        }
        for t in &subs {
            if let Err(e) = self.register_subscriber(t) {
                errors.push(e.to_string());
            }
        }
        for s in &srvs {
            if let Err(e) = self.register_service(s) {
                errors.push(e.to_string());
            }
        }
        for e in errors {
            self.say(&format!("re-registration: {e}"));
        }
        (pubs.len() + subs.len(), srvs.len())
    }
}

/// One XML-RPC call following the ROS API convention (`[code, statusMessage, value]`).
pub fn call(
    uri: &str,
    method: &str,
    params: &[Value],
    timeout: Duration,
) -> Result<(i32, String, Value), NodeError> {
    let err = |message: String| NodeError::Call {
        method: method.into(),
        uri: uri.into(),
        message,
    };
    let body = http::post(uri, &xmlrpc::method_call(method, params), timeout).map_err(|e| {
        err(match e {
            // The URI is already in the message.
            http::HttpError::Io { source, .. } => source.to_string(),
            http::HttpError::Protocol { message, .. } => message,
            e => e.to_string(),
        })
    })?;
    let v = xmlrpc::parse_response(&body).map_err(|e| err(e.to_string()))?;
    match v {
        Value::Array(mut a) if a.len() == 3 => {
            let value = a.pop().unwrap_or(Value::Nil);
            let msg = a
                .pop()
                .and_then(|m| m.as_str().map(str::to_string))
                .unwrap_or_default();
            let code = a[0]
                .as_int()
                .ok_or_else(|| err(format!("status code is {}", a[0].describe())))?;
            Ok((code, msg, value))
        }
        other => Err(err(format!(
            "expected [code, message, value], got {}",
            other.describe()
        ))),
    }
}

fn watchdog(weak: std::sync::Weak<Inner>) {
    let mut last_resync = Instant::now();
    loop {
        let period = match weak.upgrade() {
            Some(inner) => inner.cfg.watchdog_period,
            None => return,
        };
        std::thread::sleep(period);
        let Some(inner) = weak.upgrade() else { return };
        if inner.shutdown.load(Ordering::Relaxed) {
            return;
        }
        {
            let was_up = inner.master_up.load(Ordering::Relaxed);
            match inner.master_call("getPid", vec![inner.caller()]) {
                Err(e) => {
                    if was_up {
                        inner.master_up.store(false, Ordering::Relaxed);
                        inner.say(&format!(
                            "lost the ROS master at {} ({e}); will register again when it is back",
                            inner.cfg.master_uri
                        ));
                    }
                }
                Ok(pid) => {
                    let pid = pid.as_int();
                    let restarted = *lock(&inner.master_pid) != pid;
                    if !was_up || restarted {
                        *lock(&inner.master_pid) = pid;
                        let (topics, services) = inner.reregister_all();
                        NodeStats::bump(&inner.stats.reregistrations);
                        inner.master_up.store(true, Ordering::Relaxed);
                        inner.say(&format!(
                            "ROS master at {} is back{} (pid {}); registered {topics} topics and \
                             {services} services again",
                            inner.cfg.master_uri,
                            if restarted { ", restarted" } else { "" },
                            pid.map_or("?".into(), |p| p.to_string())
                        ));
                        last_resync = Instant::now();
                    } else if last_resync.elapsed() >= inner.cfg.resync_period {
                        inner.resync_subscriptions();
                        last_resync = Instant::now();
                    }
                }
            }
        }
    }
}

fn slave_api(inner: &Arc<Inner>, body: &str) -> String {
    let (method, params) = match xmlrpc::parse_call(body) {
        Ok(c) => c,
        Err(e) => {
            inner.say(&format!("slave API: dropped a malformed call: {e}"));
            return xmlrpc::fault_response(-1, &e.to_string());
        }
    };
    let str_at = |i: usize| params.get(i).and_then(Value::as_str).unwrap_or("");
    let list = |m: &BTreeMap<String, TypeInfo>| {
        Value::Array(
            m.iter()
                .map(|(t, i)| Value::Array(vec![t.clone().into(), i.msg_type.clone().into()]))
                .collect(),
        )
    };
    let v = match method.as_str() {
        "getPid" => api_result(1, "", Value::Int(std::process::id() as i32)),
        "getMasterUri" => api_result(1, "", inner.cfg.master_uri.clone().into()),
        "getBusStats" => api_result(
            1,
            "",
            Value::Array(vec![
                Value::Array(vec![]),
                Value::Array(vec![]),
                Value::Array(vec![]),
            ]),
        ),
        "getBusInfo" => api_result(1, "", Value::Array(vec![])),
        "getSubscriptions" => {
            let m: BTreeMap<_, _> = lock(&inner.subs)
                .iter()
                .map(|(k, e)| (k.clone(), e.info.clone()))
                .collect();
            api_result(1, "", list(&m))
        }
        "getPublications" => {
            let m: BTreeMap<_, _> = lock(&inner.pubs)
                .iter()
                .map(|(k, e)| (k.clone(), e.info.clone()))
                .collect();
            api_result(1, "", list(&m))
        }
        "paramUpdate" => api_result(1, "", Value::Int(0)),
        "shutdown" => {
            inner.say(&format!(
                "{} asked this node to shut down ({}); ignored: stop the planner instead",
                str_at(0),
                str_at(1)
            ));
            api_result(1, "", Value::Int(0))
        }
        "publisherUpdate" => {
            let topic = str_at(1).to_string();
            let uris: Vec<String> = params
                .get(2)
                .and_then(Value::as_array)
                .unwrap_or(&[])
                .iter()
                .filter_map(|u| u.as_str().map(str::to_string))
                .collect();
            inner.connect_publishers(&topic, &uris);
            api_result(1, "", Value::Int(0))
        }
        "requestTopic" => {
            let topic = str_at(1);
            let tcpros = params
                .get(2)
                .and_then(Value::as_array)
                .unwrap_or(&[])
                .iter()
                .any(|p| {
                    p.as_array().and_then(|a| a.first()).and_then(Value::as_str) == Some("TCPROS")
                });
            if !lock(&inner.pubs).contains_key(topic) {
                api_result(
                    -1,
                    &format!("{topic} is not a publication of this node"),
                    Value::Int(0),
                )
            } else if !tcpros {
                api_result(
                    0,
                    "no supported protocol (this node speaks TCPROS)",
                    Value::Array(vec![]),
                )
            } else {
                api_result(
                    1,
                    "ready",
                    Value::Array(vec![
                        "TCPROS".into(),
                        inner.cfg.host.clone().into(),
                        Value::Int(inner.tcpros_port as i32),
                    ]),
                )
            }
        }
        other => api_result(-1, &format!("unknown method {other}"), Value::Int(0)),
    };
    xmlrpc::method_response(&v)
}

struct SubscriberJob {
    topic: String,
    publisher_uri: String,
    info: TypeInfo,
    /// This node was connected to this publisher before (its connection closed).
    redial: bool,
}

/// Why a subscriber connection ended.
#[derive(Debug, thiserror::Error)]
pub enum SubscriberError {
    /// The publisher's header did not parse.
    #[error("malformed connection header: {0}")]
    Header(TcprosError),
    /// The publisher refused the connection.
    #[error("the publisher refused: {0}")]
    Refused(String),
    /// The publisher's md5sum or type differs from ours.
    #[error(
        "the publisher sends {their_type} (md5 {their_md5}), this node expects {our_type} (md5 {our_md5})"
    )]
    Md5Mismatch {
        /// Their type.
        their_type: String,
        /// Their md5.
        their_md5: String,
        /// Our type.
        our_type: String,
        /// Our md5.
        our_md5: String,
    },
    /// A frame was malformed or too large (after `after` good messages).
    #[error("malformed message frame after {after} messages: {source}")]
    Frame {
        /// Messages received before.
        after: u64,
        /// What was wrong.
        source: TcprosError,
    },
    /// The connection closed or failed between frames.
    #[error("connection closed after {after} messages")]
    Closed {
        /// Messages received.
        after: u64,
    },
}

/// The subscriber side of one TCPROS connection on an open stream: sends our header, checks
/// the publisher's, then hands each frame to `on_message` until the connection ends. Returns
/// why it ended.
pub fn receive_topic<S: Read + Write>(
    stream: &mut S,
    caller_id: &str,
    topic: &str,
    ty: &TypeInfo,
    max_frame: usize,
    on_message: &mut dyn FnMut(Vec<u8>),
) -> SubscriberError {
    if let Err(e) = tcpros::write_header(
        stream,
        &[
            ("callerid", caller_id),
            ("topic", topic),
            ("md5sum", &ty.md5),
            ("type", &ty.msg_type),
            ("message_definition", &ty.definition),
            ("tcp_nodelay", "1"),
        ],
    ) {
        return SubscriberError::Header(e);
    }
    let h = match tcpros::read_header(stream) {
        Ok(h) => h,
        Err(e) => return SubscriberError::Header(e),
    };
    if let Some(e) = h.get("error") {
        return SubscriberError::Refused(e.clone());
    }
    let their_md5 = h.get("md5sum").cloned().unwrap_or_default();
    let their_type = h.get("type").cloned().unwrap_or_default();
    let md5_ok = their_md5 == ty.md5 || their_md5 == "*";
    let type_ok = their_type.is_empty() || their_type == ty.msg_type || their_type == "*";
    if !md5_ok || !type_ok {
        return SubscriberError::Md5Mismatch {
            their_type,
            their_md5,
            our_type: ty.msg_type.clone(),
            our_md5: ty.md5.clone(),
        };
    }
    let mut n = 0;
    loop {
        match tcpros::read_frame(stream, max_frame) {
            Ok(f) => {
                n += 1;
                on_message(f);
            }
            Err(e) if e.is_eof() => return SubscriberError::Closed { after: n },
            Err(TcprosError::Io(_)) => return SubscriberError::Closed { after: n },
            Err(source) => return SubscriberError::Frame { after: n, source },
        }
    }
}

fn run_subscriber(inner: &Arc<Inner>, job: SubscriberJob) {
    let finish = |inner: &Arc<Inner>, broke_protocol: bool| {
        if let Some(e) = lock(&inner.subs).get_mut(&job.topic) {
            e.connected.remove(&job.publisher_uri);
            if broke_protocol {
                e.refused.insert(job.publisher_uri.clone());
            }
        }
    };
    let done = |inner: &Arc<Inner>| finish(inner, false);
    let r = call(
        &job.publisher_uri,
        "requestTopic",
        &[
            inner.caller(),
            job.topic.clone().into(),
            Value::Array(vec![Value::Array(vec!["TCPROS".into()])]),
        ],
        inner.cfg.call_timeout,
    );
    let addr = match r {
        Ok((1, _, Value::Array(p))) if p.len() >= 3 => {
            match (p[0].as_str(), p[1].as_str(), p[2].as_int()) {
                (Some("TCPROS"), Some(h), Some(port)) if (1..=65535).contains(&port) => {
                    (h.to_string(), port as u16)
                }
                _ => {
                    inner.say(&format!(
                        "{}: publisher {} answered requestTopic with unusable parameters; not connected",
                        job.topic, job.publisher_uri
                    ));
                    return finish(inner, true);
                }
            }
        }
        Ok((code, msg, _)) => {
            inner.say(&format!(
                "{}: publisher {} declined requestTopic (code {code}: {msg})",
                job.topic, job.publisher_uri
            ));
            return finish(inner, true);
        }
        Err(e) => {
            // Publishers that went away stay in the master's list for a while; not an error.
            let _ = e;
            return done(inner);
        }
    };
    let stream = http::resolve(&addr.0, addr.1)
        .and_then(|a| TcpStream::connect_timeout(&a, inner.cfg.call_timeout));
    let mut stream = match stream {
        Ok(s) => s,
        Err(e) => {
            // A redial that fails is retried at the next resync without another line.
            if !job.redial {
                inner.say(&format!(
                    "{}: cannot connect to publisher {} at {}:{}: {e}",
                    job.topic, job.publisher_uri, addr.0, addr.1
                ));
            }
            return done(inner);
        }
    };
    let _ = stream.set_nodelay(true);
    let _ = stream.set_read_timeout(None);
    let _tracked = Tracked::new(inner, &stream);
    if inner.shutdown.load(Ordering::Relaxed) {
        return done(inner);
    }
    NodeStats::bump(&inner.stats.connections_out);
    if let Some(e) = lock(&inner.subs).get_mut(&job.topic) {
        e.dialled.insert(job.publisher_uri.clone());
    }
    if job.redial {
        NodeStats::bump(&inner.stats.redials);
        inner.say(&format!(
            "{}: reconnected to publisher {} (its connection had closed)",
            job.topic, job.publisher_uri
        ));
    }
    let tx = lock(&inner.tx).clone();
    let (topic, publisher) = (job.topic.clone(), job.publisher_uri.clone());
    let stats = &inner.stats;
    let end = receive_topic(
        &mut stream,
        &inner.cfg.name,
        &job.topic,
        &job.info,
        inner.cfg.max_frame,
        &mut |data| {
            NodeStats::bump(&stats.messages_in);
            let _ = tx.send(Incoming {
                topic: topic.clone(),
                data,
                publisher: publisher.clone(),
                received: Instant::now(),
            });
        },
    );
    match &end {
        SubscriberError::Closed { .. } => {}
        SubscriberError::Header(_) => NodeStats::bump(&stats.bad_headers),
        SubscriberError::Md5Mismatch { .. } => NodeStats::bump(&stats.md5_mismatches),
        SubscriberError::Frame { .. } => NodeStats::bump(&stats.malformed_frames),
        // rospy and roscpp publishers refuse a subscriber whose md5sum differs.
        SubscriberError::Refused(e) if e.contains("md5") || e.contains("type") => {
            NodeStats::bump(&stats.md5_mismatches)
        }
        SubscriberError::Refused(_) => {}
    }
    let broke_protocol = !matches!(end, SubscriberError::Closed { .. });
    if broke_protocol {
        inner.say(&format!(
            "{}: dropped the connection to publisher {}: {end}",
            job.topic, job.publisher_uri
        ));
    }
    finish(inner, broke_protocol);
}

fn handle_tcpros(inner: &Arc<Inner>, mut s: TcpStream) {
    let _tracked = Tracked::new(inner, &s);
    let _ = s.set_read_timeout(Some(Duration::from_secs(10)));
    let _ = s.set_nodelay(true);
    let peer = s.peer_addr().map_or("?".into(), |a| a.to_string());
    let h = match tcpros::read_header(&mut s) {
        Ok(h) => h,
        Err(e) => {
            NodeStats::bump(&inner.stats.bad_headers);
            inner.say(&format!("TCPROS connection from {peer}: dropped: {e}"));
            return;
        }
    };
    NodeStats::bump(&inner.stats.connections_in);
    let caller = h.get("callerid").cloned().unwrap_or_else(|| peer.clone());
    if let Some(service) = h.get("service") {
        serve_service(inner, s, &h, service.clone(), caller);
    } else if let Some(topic) = h.get("topic") {
        serve_subscriber(inner, s, &h, topic.clone(), caller);
    } else {
        NodeStats::bump(&inner.stats.bad_headers);
        inner.say(&format!(
            "TCPROS connection from {caller}: header names neither a topic nor a service"
        ));
        let _ = tcpros::write_header(
            &mut s,
            &[("error", "header names neither topic nor service")],
        );
    }
}

fn serve_subscriber(
    inner: &Arc<Inner>,
    mut s: TcpStream,
    h: &tcpros::Header,
    topic: String,
    caller: String,
) {
    let theirs = h.get("md5sum").cloned().unwrap_or_default();
    let (rx, info, latch, last) = {
        let mut pubs = lock(&inner.pubs);
        let Some(e) = pubs.get_mut(&topic) else {
            drop(pubs);
            let _ = tcpros::write_header(
                &mut s,
                &[(
                    "error",
                    &format!("{topic} is not published by {}", inner.cfg.name),
                )],
            );
            return;
        };
        if theirs != e.info.md5 && theirs != "*" {
            let msg = format!(
                "md5sum mismatch on {topic}: {caller} wants {theirs}, {} publishes {} ({})",
                inner.cfg.name, e.info.md5, e.info.msg_type
            );
            drop(pubs);
            NodeStats::bump(&inner.stats.md5_mismatches);
            inner.say(&msg);
            let _ = tcpros::write_header(&mut s, &[("error", &msg)]);
            return;
        }
        let (tx, rx) = mpsc::sync_channel::<Arc<Vec<u8>>>(SUBSCRIBER_QUEUE);
        e.subscribers.push((caller.clone(), tx));
        (rx, e.info.clone(), e.latch, e.last.clone())
    };
    let latching = if latch { "1" } else { "0" };
    if tcpros::write_header(
        &mut s,
        &[
            ("callerid", &inner.cfg.name),
            ("topic", &topic),
            ("md5sum", &info.md5),
            ("type", &info.msg_type),
            ("message_definition", &info.definition),
            ("latching", latching),
        ],
    )
    .is_err()
    {
        return;
    }
    let _ = s.set_write_timeout(Some(Duration::from_secs(5)));
    if let Some(last) = last
        && s.write_all(&last).is_err()
    {
        return;
    }
    // Until the subscriber goes away or the publisher is dropped.
    while let Ok(frame) = rx.recv() {
        if s.write_all(&frame).is_err() {
            return;
        }
    }
}

fn serve_service(
    inner: &Arc<Inner>,
    mut s: TcpStream,
    h: &tcpros::Header,
    service: String,
    caller: String,
) {
    let theirs = h.get("md5sum").cloned().unwrap_or_default();
    let entry = lock(&inner.srvs).get(&service).map(|e| {
        (
            e.srv_type.clone(),
            e.md5.clone(),
            e.request_type.clone(),
            e.response_type.clone(),
            e.handler.clone(),
        )
    });
    let Some((srv_type, md5, req_t, resp_t, handler)) = entry else {
        let _ = tcpros::write_header(
            &mut s,
            &[(
                "error",
                &format!("{service} is not offered by {}", inner.cfg.name),
            )],
        );
        return;
    };
    if theirs != md5 && theirs != "*" {
        let msg = format!(
            "md5sum mismatch on service {service}: {caller} wants {theirs}, {} offers {md5} ({srv_type})",
            inner.cfg.name
        );
        NodeStats::bump(&inner.stats.md5_mismatches);
        inner.say(&msg);
        let _ = tcpros::write_header(&mut s, &[("error", &msg)]);
        return;
    }
    if tcpros::write_header(
        &mut s,
        &[
            ("callerid", &inner.cfg.name),
            ("md5sum", &md5),
            ("type", &srv_type),
            ("request_type", &req_t),
            ("response_type", &resp_t),
        ],
    )
    .is_err()
        || h.get("probe").is_some_and(|p| p == "1")
    {
        return;
    }
    let persistent = h.get("persistent").is_some_and(|p| p == "1");
    if persistent {
        let _ = s.set_read_timeout(None);
    }
    loop {
        let req = match tcpros::read_frame(&mut s, tcpros::MAX_FRAME) {
            Ok(r) => r,
            Err(e) if e.is_eof() => return,
            Err(TcprosError::Io(_)) => return,
            Err(e) => {
                NodeStats::bump(&inner.stats.malformed_frames);
                inner.say(&format!(
                    "service {service}: dropped a call from {caller}: {e}"
                ));
                return;
            }
        };
        NodeStats::bump(&inner.stats.service_calls);
        let mut out = Vec::new();
        match handler(&req) {
            Ok(resp) => {
                out.push(1u8);
                out.extend_from_slice(&tcpros::frame(&resp));
            }
            Err(msg) => {
                out.push(0u8);
                out.extend_from_slice(&tcpros::frame(msg.as_bytes()));
            }
        }
        if s.write_all(&out).is_err() || !persistent {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_resolve() {
        assert_eq!(
            resolve_name("/umbrella", "~submit_task").unwrap(),
            "/umbrella/submit_task"
        );
        assert_eq!(resolve_name("/umbrella", "Ut1/goal").unwrap(), "/Ut1/goal");
        assert_eq!(
            resolve_name("/umbrella", "/diagnostics").unwrap(),
            "/diagnostics"
        );
        for bad in ["", "/", "a//b", "/1abc", "/a b", "~"] {
            assert!(resolve_name("/umbrella", bad).is_err(), "{bad:?}");
        }
    }

    /// A master that answers `getPid` and accepts every registration.
    fn fake_master() -> String {
        let l = http::bind("127.0.0.1").unwrap();
        let uri = format!("http://127.0.0.1:{}/", l.local_addr().unwrap().port());
        std::thread::spawn(move || {
            for s in l.incoming() {
                let Ok(s) = s else { continue };
                std::thread::spawn(move || {
                    let _ = http::serve_one(s, &|body| {
                        let v = match xmlrpc::parse_call(body) {
                            Ok((m, _)) if m == "getPid" => api_result(1, "", Value::Int(4242)),
                            Ok(_) => api_result(1, "", Value::Array(vec![])),
                            Err(e) => api_result(-1, &e.to_string(), Value::Int(0)),
                        };
                        xmlrpc::method_response(&v)
                    });
                });
            }
        });
        uri
    }

    /// Whether the node closes `s` without a word (refused), within a few seconds.
    fn closed_unserved(s: &mut TcpStream) -> bool {
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut b = [0u8; 1];
        match s.read(&mut b) {
            Ok(n) => n == 0,
            // Still open, waiting for us to speak: served, not refused.
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                false
            }
            Err(_) => true,
        }
    }

    fn wait_for(what: &str, mut ok: impl FnMut() -> bool) {
        let t0 = Instant::now();
        while !ok() {
            assert!(t0.elapsed() < Duration::from_secs(10), "timed out: {what}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    #[test]
    fn connections_over_the_limit_are_refused_and_counted() {
        let mut cfg = NodeConfig::from_env("/limit_test");
        cfg.master_uri = fake_master();
        cfg.host = "127.0.0.1".into();
        cfg.max_connections = 3;
        cfg.watchdog_period = Duration::from_millis(200);
        let (node, _rx) = Ros1Node::start(cfg, Arc::new(|_: &str| {})).unwrap();
        let tcpros = ("127.0.0.1", node.inner.tcpros_port);
        let xmlrpc_addr = {
            let (h, p, _) = http::split_uri(node.uri()).unwrap();
            (h, p)
        };
        let sum: ServiceHandler = Arc::new(|req: &[u8]| Ok(req.iter().rev().copied().collect()));
        node.advertise_service("~echo", "test_msgs/Echo", "*", sum)
            .unwrap();

        // Silent peers fill every slot of both servers...
        let mut holders: Vec<TcpStream> = (0..3)
            .flat_map(|_| {
                [
                    TcpStream::connect(tcpros).unwrap(),
                    TcpStream::connect((xmlrpc_addr.0.as_str(), xmlrpc_addr.1)).unwrap(),
                ]
            })
            .collect();
        // ...so the next connections are closed unserved, and counted.
        for _ in 0..4 {
            let mut s = TcpStream::connect(tcpros).unwrap();
            assert!(closed_unserved(&mut s));
        }
        let mut s = TcpStream::connect((xmlrpc_addr.0.as_str(), xmlrpc_addr.1)).unwrap();
        assert!(closed_unserved(&mut s));
        assert!(call(node.uri(), "getPid", &["/x".into()], Duration::from_secs(2)).is_err());
        wait_for("refusals counted", || node.stats().connections_refused >= 6);

        // The peers leave; the node serves again, on both servers.
        holders.clear();
        wait_for("slots released", || {
            call(node.uri(), "getPid", &["/x".into()], Duration::from_secs(2))
                .is_ok_and(|(code, _, _)| code == 1)
        });
        let mut s = TcpStream::connect(tcpros).unwrap();
        tcpros::write_header(
            &mut s,
            &[
                ("callerid", "/client"),
                ("service", "/limit_test/echo"),
                ("md5sum", "*"),
            ],
        )
        .unwrap();
        let h = tcpros::read_header(&mut s).unwrap();
        assert_eq!(h["type"], "test_msgs/Echo");
        s.write_all(&tcpros::frame(b"abc")).unwrap();
        let mut ok = [0u8; 1];
        s.read_exact(&mut ok).unwrap();
        assert_eq!(ok[0], 1);
        assert_eq!(tcpros::read_frame(&mut s, 100).unwrap(), b"cba");
        assert!(node.stats().connections_refused >= 6);
        node.shutdown();
    }

    #[test]
    fn publishers_over_the_limit_are_not_dialled() {
        let mut cfg = NodeConfig::from_env("/dial_test");
        cfg.master_uri = fake_master();
        cfg.host = "127.0.0.1".into();
        cfg.max_connections = 2;
        let (node, _rx) = Ros1Node::start(cfg, Arc::new(|_: &str| {})).unwrap();
        let topic = node
            .subscribe::<crate::msgs::geometry_msgs::PoseStamped>("/p")
            .unwrap();
        // A publisher that accepts requestTopic calls and never answers them holds its slot.
        let l = http::bind("127.0.0.1").unwrap();
        let port = l.local_addr().unwrap().port();
        let held = Arc::new(Mutex::new(Vec::new()));
        let h2 = held.clone();
        std::thread::spawn(move || {
            for s in l.incoming().flatten() {
                lock(&h2).push(s);
            }
        });
        let uris: Vec<String> = (0..50)
            .map(|i| format!("http://127.0.0.1:{port}/p{i}"))
            .collect();
        node.inner.connect_publishers(&topic, &uris);
        assert_eq!(lock(&node.inner.subs)[&topic].connected.len(), 2);
        assert_eq!(node.stats().connections_refused, 48);
        node.shutdown();
    }

    /// A scripted publisher on the other end of an in-memory stream.
    struct Scripted {
        input: std::io::Cursor<Vec<u8>>,
        written: Vec<u8>,
    }
    impl Read for Scripted {
        fn read(&mut self, b: &mut [u8]) -> std::io::Result<usize> {
            self.input.read(b)
        }
    }
    impl Write for Scripted {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.written.extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn run(input: Vec<u8>) -> (SubscriberError, Vec<Vec<u8>>, tcpros::Header) {
        use crate::msgs::geometry_msgs::PoseStamped;
        let mut s = Scripted {
            input: std::io::Cursor::new(input),
            written: Vec::new(),
        };
        let mut got = Vec::new();
        let end = receive_topic(
            &mut s,
            "/umbrella",
            "/vrpn_client_node/a1/pose",
            &TypeInfo::of::<PoseStamped>(),
            1024,
            &mut |m| got.push(m),
        );
        let ours = tcpros::read_header(&mut s.written.as_slice()).unwrap();
        (end, got, ours)
    }

    #[test]
    fn subscriber_checks_md5_and_frames() {
        use crate::msgs::geometry_msgs::PoseStamped;
        let good_header = tcpros::encode_header(&[
            ("callerid", "/vrpn"),
            ("md5sum", PoseStamped::MD5),
            ("type", PoseStamped::TYPE),
        ]);
        let msg = PoseStamped::default().serialize();
        // Good messages, then a clean close.
        let mut input = good_header.clone();
        input.extend(tcpros::frame(&msg));
        input.extend(tcpros::frame(&msg));
        let (end, got, ours) = run(input);
        assert!(matches!(end, SubscriberError::Closed { after: 2 }), "{end}");
        assert_eq!(got.len(), 2);
        assert_eq!(ours["md5sum"], PoseStamped::MD5);
        assert_eq!(ours["topic"], "/vrpn_client_node/a1/pose");

        // Wrong md5.
        let bad =
            tcpros::encode_header(&[("md5sum", "0123"), ("type", "geometry_msgs/PoseStamped")]);
        let (end, got, _) = run(bad);
        assert!(matches!(end, SubscriberError::Md5Mismatch { .. }), "{end}");
        assert!(end.to_string().contains("md5 0123"), "{end}");
        assert!(got.is_empty());

        // A refusal.
        let (end, _, _) = run(tcpros::encode_header(&[("error", "no such topic")]));
        assert!(end.to_string().contains("refused: no such topic"));

        // An oversized frame after one good message.
        let mut input = good_header.clone();
        input.extend(tcpros::frame(&msg));
        input.extend(5000u32.to_le_bytes());
        let (end, got, _) = run(input);
        assert!(
            matches!(end, SubscriberError::Frame { after: 1, .. }),
            "{end}"
        );
        assert_eq!(got.len(), 1);

        // Garbage instead of a header.
        let (end, _, _) = run(vec![8, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8]);
        assert!(matches!(end, SubscriberError::Header(_)), "{end}");
        let (end, _, _) = run(vec![0xff, 0xff, 0xff, 0x7f]);
        assert!(
            matches!(end, SubscriberError::Header(TcprosError::TooLarge { .. })),
            "{end}"
        );
    }
}
