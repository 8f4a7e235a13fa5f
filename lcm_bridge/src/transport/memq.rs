//! In-process provider: messages go to every endpoint of a bus (the sender
//! included, like the official `memq://` and like multicast loopback).

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, OnceLock, Weak};
use std::time::{Duration, Instant};

/// Messages queued per endpoint before the oldest is dropped.
pub(crate) const QUEUE_CAPACITY: usize = 4096;

pub(crate) struct Event {
    pub channel: String,
    pub data: Vec<u8>,
    pub seq: u32,
}

#[derive(Default)]
struct Queue {
    events: VecDeque<Event>,
    overflowed: u64,
}

#[derive(Default)]
pub(crate) struct Endpoint {
    queue: Mutex<Queue>,
    ready: Condvar,
}

#[derive(Default)]
struct Bus {
    endpoints: Mutex<Vec<Weak<Endpoint>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere while holding the lock leaves plain data behind;
    // keep using it rather than propagate the poison.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn buses() -> &'static Mutex<HashMap<String, Weak<Bus>>> {
    static BUSES: OnceLock<Mutex<HashMap<String, Weak<Bus>>>> = OnceLock::new();
    BUSES.get_or_init(Default::default)
}

pub(crate) struct Memq {
    bus: Arc<Bus>,
    me: Arc<Endpoint>,
}

impl Memq {
    pub(crate) fn open(name: Option<&str>) -> Memq {
        let bus = match name {
            None => Arc::new(Bus::default()),
            Some(n) => {
                let mut map = lock(buses());
                map.retain(|_, b| b.strong_count() > 0);
                match map.get(n).and_then(Weak::upgrade) {
                    Some(b) => b,
                    None => {
                        let b = Arc::new(Bus::default());
                        map.insert(n.to_string(), Arc::downgrade(&b));
                        b
                    }
                }
            }
        };
        let me = Arc::new(Endpoint::default());
        lock(&bus.endpoints).push(Arc::downgrade(&me));
        Memq { bus, me }
    }

    pub(crate) fn send(&self, channel: &str, data: &[u8], seq: u32) {
        let targets: Vec<Arc<Endpoint>> = {
            let mut eps = lock(&self.bus.endpoints);
            eps.retain(|e| e.strong_count() > 0);
            eps.iter().filter_map(Weak::upgrade).collect()
        };
        for ep in targets {
            let mut q = lock(&ep.queue);
            if q.events.len() >= QUEUE_CAPACITY {
                q.events.pop_front();
                q.overflowed += 1;
            }
            q.events.push_back(Event {
                channel: channel.to_string(),
                data: data.to_vec(),
                seq,
            });
            drop(q);
            ep.ready.notify_all();
        }
    }

    /// Next event, waiting up to `wait`; also returns overflow drops since the last call.
    pub(crate) fn recv(&self, wait: Duration) -> (Option<Event>, u64) {
        let deadline = Instant::now() + wait;
        let mut q = lock(&self.me.queue);
        loop {
            let over = std::mem::take(&mut q.overflowed);
            if let Some(e) = q.events.pop_front() {
                return (Some(e), over);
            }
            let now = Instant::now();
            if now >= deadline {
                return (None, over);
            }
            q.overflowed += over;
            q = match self.me.ready.wait_timeout(q, deadline - now) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
    }
}
