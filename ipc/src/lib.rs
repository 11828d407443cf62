//! `ipc`: the iceoryx2 plumbing every quadstack process shares, so that no process spells a
//! service setting or a message check of its own.
//!
//! - [`Bus`]: the node of one process in one deployment. All its files carry the deployment's
//!   iceoryx2 prefix, and every service is `quadstack/<deployment>/<topic>`, so two
//!   deployments (or two tests) on one machine never meet.
//! - [`Outbox`] / [`Inbox`]: a publish-subscribe service paired with an event service of the
//!   same name. Sending publishes the sample and notifies; receiving blocks on the event
//!   (no busy loop, no polling sleep) and drains every pending sample. An inbox refuses and
//!   counts samples with non-finite fields or a timestamp going backwards.
//! - [`LoopStats`]: loop period percentiles, deadline misses, input ages for `health`,
//!   without allocating.
//! - [`stop_requested`]: SIGINT/SIGTERM, observed by every wait loop.

pub mod alloc;
pub mod convert;
pub mod link;
pub mod stats;
pub mod udp;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use shared_types::{iceoryx2_prefix, service_name, Topic};

pub use link::{Link, LinkIn, LinkOut};
pub use stats::LoopStats;

/// A message an inbox can check: finite fields, a timestamp, a step.
pub trait Message: Copy + Default + std::fmt::Debug + ZeroCopySend + 'static {
    fn timestamp_ns(&self) -> u64;
    fn seq(&self) -> u64;
    /// Every floating-point field is finite.
    fn is_finite(&self) -> bool;
}

/// Service settings, identical in every process (iceoryx2 refuses mismatched ones).
const MAX_PUBLISHERS: usize = 4;
const MAX_SUBSCRIBERS: usize = 16;
const MAX_NODES: usize = 24;
const BUFFER: usize = 64;
const MAX_NOTIFIERS: usize = 8;
const MAX_LISTENERS: usize = 16;

/// The value a topic's blackboard holds: the newest message and a write counter (0: never
/// written), so a reader sees each write once and never mistakes the initial value for one.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct Slot<T: Message> {
    pub written: u64,
    pub msg: T,
}

type Board = iceoryx2::service::port_factory::blackboard::PortFactory<ipc::Service, u64>;
type PubSub<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// How a topic's samples travel.
///
/// The control chain (and the benchmark topics) use iceoryx2's blackboard pattern: one
/// writer per topic, the newest value in shared memory, updated by copy without a heap
/// allocation (publish-subscribe allocates one reference count per loaned sample in 0.10, see
/// `tests/alloc.rs`). A consumer woken by the event reads the newest value; in lockstep the
/// plant does not publish step k+1 before the chain has answered step k, so nothing is
/// overwritten unread; in real time the newest value is what a controller wants. `health`
/// has one publisher per process and stays publish-subscribe (10 Hz, outside the control
/// path).
fn uses_board(topic: Topic) -> bool {
    !matches!(topic, Topic::Health)
}

/// The key of the one entry of every board.
const KEY: u64 = 0;
/// How long a board's producer must have been gone before its readers look for a restarted
/// one on the next incarnation's board.
const FOLLOW_AFTER: Duration = Duration::from_millis(200);
/// Boards per topic, at most: one per producer incarnation (see [`writable_board`]).
const MAX_INCARNATIONS: u64 = 64;

/// The board of `topic` for producer incarnation `n`: `quadstack/<deployment>/<topic>/b<n>`.
fn board_name(deployment: &str, topic: Topic, n: u64) -> Result<ServiceName> {
    let name = format!("{}/b{n}", service_name(deployment, topic));
    ServiceName::new(&name).map_err(|e| anyhow!("service name `{name}`: {e:?}"))
}

/// What opening a board found.
enum Opened {
    Board(Board),
    /// No such board.
    Absent,
    /// There, but not usable: still corrupted (or hanging in creation) after
    /// [`CREATION_WAIT`], i.e. left half-made by a producer that died creating it.
    Unusable,
}

/// How long opening a board retries one that its creator is still setting up (iceoryx2
/// reports a board between its static config and its data segments as corrupted).
const CREATION_WAIT: Duration = Duration::from_millis(200);

/// Open a board; one iceoryx2 reports as corrupted is retried for up to `wait` (start-up:
/// [`CREATION_WAIT`]; a running loop following a restarted producer passes zero and looks
/// again at its next check).
fn open_board(node: &Node<ipc::Service>, name: &ServiceName, wait: Duration) -> Result<Opened> {
    use iceoryx2::service::builder::blackboard::BlackboardOpenError as E;
    let deadline = Instant::now() + wait;
    loop {
        match node
            .service_builder(name)
            .blackboard_opener::<u64>()
            .max_readers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open()
        {
            Ok(b) => return Ok(Opened::Board(b)),
            Err(E::DoesNotExist) => return Ok(Opened::Absent),
            Err(E::ServiceInCorruptedState | E::HangsInCreation | E::IsMarkedForDestruction) => {
                if Instant::now() >= deadline {
                    return Ok(Opened::Unusable);
                }
                // Start-up only (wait is zero in a running loop).
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(anyhow!("opening board `{}`: {e:?}", name.as_str())),
        }
    }
}

type Writing<T> = (
    Board,
    iceoryx2::port::writer::Writer<ipc::Service, u64>,
    iceoryx2::port::writer::EntryHandleMut<ipc::Service, u64, Slot<T>>,
);

/// The producer's side of a topic. iceoryx2 0.10 leaves a killed writer's entry marked as
/// taken, so a restarted producer cannot write that board again: it moves on to the next
/// incarnation's board (`b1`, `b2`, ...), and readers follow once the old one has no writer.
/// A live second producer is refused.
fn writable_board<T: Message>(
    node: &Node<ipc::Service>,
    deployment: &str,
    topic: Topic,
) -> Result<Writing<T>> {
    use iceoryx2::service::builder::blackboard::BlackboardCreateError as E;
    'incarnations: for n in 0..MAX_INCARNATIONS {
        let name = board_name(deployment, topic, n)?;
        // There already, or being made or removed by another process: open it instead; gone
        // again meanwhile: try to create it once more (bounded).
        let mut tries = 0;
        let board = loop {
            match node
                .service_builder(&name)
                .blackboard_creator::<u64>()
                .max_readers(MAX_SUBSCRIBERS)
                .max_nodes(MAX_NODES)
                .add::<Slot<T>>(KEY, Slot::default())
                .create()
            {
                Ok(b) => break b,
                Err(
                    E::AlreadyExists
                    | E::IsBeingCreatedByAnotherInstance
                    | E::ServiceInCorruptedState
                    | E::HangsInCreation,
                ) => match open_board(node, &name, CREATION_WAIT)? {
                    Opened::Board(b) => break b,
                    Opened::Unusable => continue 'incarnations,
                    Opened::Absent if tries < 10 => tries += 1,
                    Opened::Absent => continue 'incarnations,
                },
                Err(e) => return Err(anyhow!("creating board `{}`: {e:?}", name.as_str())),
            }
        };
        let writer = board
            .writer_builder()
            .create()
            .map_err(|e| anyhow!("writer on {} (one producer per topic): {e:?}", topic.name()))?;
        match writer.entry::<Slot<T>>(&KEY) {
            Ok(entry) => return Ok((board, writer, entry)),
            Err(iceoryx2::port::writer::EntryHandleMutError::HandleAlreadyExists) => continue,
            Err(e) => return Err(anyhow!("entry of {}: {e:?}", topic.name())),
        }
    }
    Err(anyhow!(
        "{}: no free board after {MAX_INCARNATIONS} producer restarts",
        topic.name()
    ))
}

type Reading<T> = (
    Board,
    iceoryx2::port::reader::Reader<ipc::Service, u64>,
    iceoryx2::port::reader::EntryHandle<ipc::Service, u64, Slot<T>>,
    u64,
);

/// The consumer's side: the newest incarnation's board from `from` on; `None` if none exists.
/// `wait`: how long a board reported corrupted is retried ([`open_board`]).
fn readable_board<T: Message>(
    node: &Node<ipc::Service>,
    deployment: &str,
    topic: Topic,
    from: u64,
    wait: Duration,
) -> Result<Option<Reading<T>>> {
    let mut found = None;
    for n in from..MAX_INCARNATIONS {
        match open_board(node, &board_name(deployment, topic, n)?, wait)? {
            Opened::Board(b) => found = Some((n, b)),
            // A half-made board of a producer that died creating it: its successor is next.
            Opened::Unusable => continue,
            Opened::Absent => break,
        }
    }
    let Some((n, board)) = found else {
        return Ok(None);
    };
    let reader = board
        .reader_builder()
        .create()
        .map_err(|e| anyhow!("reader on {}: {e:?}", topic.name()))?;
    let entry = reader
        .entry::<Slot<T>>(&KEY)
        .map_err(|e| anyhow!("entry of {} (message type?): {e:?}", topic.name()))?;
    Ok(Some((board, reader, entry, n)))
}

/// The node of one process in one deployment.
pub struct Bus {
    node: std::rc::Rc<Node<ipc::Service>>,
    deployment: String,
    link: Option<Arc<dyn Link>>,
}

/// The iceoryx2 config of a deployment (its file prefix).
pub fn deployment_config(deployment: &str) -> Result<Config> {
    let mut config = Config::default();
    let prefix = iceoryx2_prefix(deployment);
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| {
        anyhow!("deployment name `{deployment}` does not make a valid file prefix: {e:?}")
    })?;
    Ok(config)
}

impl Bus {
    /// Create the node `name` in `deployment`.
    pub fn open(deployment: &str, name: &str) -> Result<Self> {
        set_log_level(LogLevel::Error);
        let config = deployment_config(deployment)?;
        let node_name = NodeName::new(name).map_err(|e| anyhow!("node name `{name}`: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| {
                anyhow!("creating iceoryx2 node `{name}` in deployment `{deployment}`: {e:?}")
            })?;
        Ok(Self {
            node: std::rc::Rc::new(node),
            deployment: deployment.to_string(),
            link: None,
        })
    }

    /// Carry the control chain's samples over another transport (UDP on loopback here, Zenoh
    /// in `ground_link`) instead of iceoryx2, for comparison. Supervision topics (`health`,
    /// `monitor`) stay on iceoryx2, as do the node, its name and cleanup, so `status` and the
    /// supervisor work the same whatever carries the chain.
    pub fn with_link(mut self, link: Option<Arc<dyn Link>>) -> Self {
        self.link = link;
        self
    }

    /// The transport carrying `topic` when it is not iceoryx2.
    fn link_for(&self, topic: Topic) -> Option<&Arc<dyn Link>> {
        match topic {
            Topic::Health | Topic::Monitor => None,
            _ => self.link.as_ref(),
        }
    }

    fn pubsub<T: Message>(
        &self,
        topic: Topic,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>>
    {
        let name = service_name(&self.deployment, topic);
        let sn = ServiceName::new(&name).map_err(|e| anyhow!("service name `{name}`: {e:?}"))?;
        self.node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .history_size(1)
            .subscriber_max_buffer_size(BUFFER)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow!("opening service `{name}`: {e:?}"))
    }

    fn event(
        &self,
        topic: Topic,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
        let name = service_name(&self.deployment, topic);
        let sn = ServiceName::new(&name).map_err(|e| anyhow!("service name `{name}`: {e:?}"))?;
        self.node
            .service_builder(&sn)
            .event()
            .max_notifiers(MAX_NOTIFIERS)
            .max_listeners(MAX_LISTENERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| anyhow!("opening event service `{name}`: {e:?}"))
    }

    /// A publisher with its wake-up notifier.
    pub fn outbox<T: Message>(&self, topic: Topic) -> Result<Outbox<T>> {
        let event = self.event(topic)?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("notifier on {}: {e:?}", topic.name()))?;
        let data = if let Some(l) = self.link_for(topic) {
            DataOut::Link(std::cell::RefCell::new(l.sender(topic.name())?))
        } else if uses_board(topic) {
            let (service, writer, entry) =
                writable_board::<T>(&self.node, &self.deployment, topic)?;
            // Unique across restarts of the producer, so a reader never takes a new write for
            // one it has seen.
            let start = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(1)
                .max(1);
            DataOut::Board {
                _service: service,
                _writer: writer,
                entry,
                counter: std::cell::Cell::new(start),
            }
        } else {
            let service = self.pubsub::<T>(topic)?;
            let publisher = service
                .publisher_builder()
                .create()
                .map_err(|e| anyhow!("publisher on {}: {e:?}", topic.name()))?;
            DataOut::PubSub { service, publisher }
        };
        Ok(Outbox {
            topic,
            event,
            notifier,
            known: std::cell::Cell::new((usize::MAX, usize::MAX)),
            data,
        })
    }

    /// A subscriber with its wake-up listener (the listener is created first, so a producer
    /// that sees it can also wake it). A board topic waits up to [`OPEN_WAIT`] for its
    /// producer to create the board.
    pub fn inbox<T: Message>(&self, topic: Topic) -> Result<Inbox<T>> {
        let deadline = Instant::now() + OPEN_WAIT;
        let listener = self.listener(topic)?;
        loop {
            if let Some(data) = self.data_in::<T>(topic)? {
                return Ok(Inbox::new(topic, data, listener));
            }
            if stop_requested() {
                anyhow::bail!("stopped while waiting for the producer of {}", topic.name());
            }
            if Instant::now() >= deadline {
                anyhow::bail!(
                    "no producer created `{}` within {OPEN_WAIT:?}",
                    topic.name()
                );
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// [`Bus::inbox`] without waiting: `None` while the producer has not created the board.
    pub fn try_inbox<T: Message>(&self, topic: Topic) -> Result<Option<Inbox<T>>> {
        let listener = self.listener(topic)?;
        Ok(self
            .data_in::<T>(topic)?
            .map(|data| Inbox::new(topic, data, listener)))
    }

    fn listener(&self, topic: Topic) -> Result<Listener<ipc::Service>> {
        self.event(topic)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("listener on {}: {e:?}", topic.name()))
    }

    /// The consumer's data port of `topic`; `None` while a board's producer has not made it.
    fn data_in<T: Message>(&self, topic: Topic) -> Result<Option<DataIn<T>>> {
        let data = if let Some(l) = self.link_for(topic) {
            DataIn::Link(l.receiver(topic.name())?)
        } else if uses_board(topic) {
            let Some((service, reader, entry, n)) =
                readable_board::<T>(&self.node, &self.deployment, topic, 0, CREATION_WAIT)?
            else {
                return Ok(None);
            };
            DataIn::Board {
                service,
                _reader: reader,
                entry,
                last_written: 0,
                incarnation: n,
                node: std::rc::Rc::clone(&self.node),
                deployment: self.deployment.clone(),
                checked: Instant::now(),
                gone_since: None,
            }
        } else {
            let service = self.pubsub::<T>(topic)?;
            let subscriber = service
                .subscriber_builder()
                .buffer_size(BUFFER)
                .create()
                .map_err(|e| anyhow!("subscriber on {}: {e:?}", topic.name()))?;
            DataIn::PubSub {
                service,
                subscriber,
            }
        };
        Ok(Some(data))
    }

    pub fn deployment(&self) -> &str {
        &self.deployment
    }

    /// Remove the stale resources of dead nodes of this deployment; returns how many.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }

    /// Names of the live nodes of a deployment (for `quadstack status`).
    pub fn live_nodes(deployment: &str) -> Result<Vec<(String, Option<i32>)>> {
        let config = deployment_config(deployment)?;
        let mut out = Vec::new();
        Node::<ipc::Service>::list(&config, |state| {
            if let NodeState::Alive(view) = state {
                use iceoryx2::node::NodeView;
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_string())
                    .unwrap_or_default();
                out.push((
                    name,
                    view.id().pid::<ipc::Service>().ok().map(|p| p.value()),
                ));
            }
            CallbackProgression::Continue
        })
        .map_err(|e| anyhow!("listing nodes of `{deployment}`: {e:?}"))?;
        Ok(out)
    }

    /// Delete every iceoryx2 file of a deployment (shared memory in /dev/shm, node, service and
    /// event files under /tmp/iceoryx2). Only for a deployment with no live node: then all of
    /// them are stale, and deleting them does not depend on iceoryx2 being able to open a
    /// segment a killed process left half-built. Returns how many files were removed.
    pub fn purge(deployment: &str) -> Result<usize> {
        if !Self::live_nodes(deployment)?.is_empty() {
            anyhow::bail!("deployment `{deployment}` has live nodes: not purging its files");
        }
        let prefix = iceoryx2_prefix(deployment);
        fn walk(dir: &std::path::Path, prefix: &str, n: &mut usize) {
            let Ok(rd) = std::fs::read_dir(dir) else {
                return;
            };
            for e in rd.flatten() {
                let p = e.path();
                let name = e.file_name().to_string_lossy().into_owned();
                if p.is_dir() {
                    walk(&p, prefix, n);
                } else if name.starts_with(prefix) && std::fs::remove_file(&p).is_ok() {
                    *n += 1;
                }
            }
        }
        let mut n = 0;
        walk(std::path::Path::new("/dev/shm"), &prefix, &mut n);
        walk(std::path::Path::new("/tmp/iceoryx2"), &prefix, &mut n);
        Ok(n)
    }

    /// Remove the stale resources of every dead node of a deployment (after a crash or a
    /// SIGKILL); returns how many were removed.
    pub fn remove_dead_nodes(deployment: &str) -> Result<usize> {
        let config = deployment_config(deployment)?;
        let mut removed = 0;
        Node::<ipc::Service>::list(&config, |state| {
            if let NodeState::Dead(view) = state {
                if view.try_remove_stale_resources().is_ok() {
                    removed += 1;
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| anyhow!("listing nodes of `{deployment}`: {e:?}"))?;
        Ok(removed)
    }
}

/// How long [`Bus::inbox`] waits for the producer of a board topic to create it.
pub const OPEN_WAIT: Duration = Duration::from_secs(20);

// One per port, made once at start-up: the size difference costs nothing, a Box would add an
// indirection to every send.
#[allow(clippy::large_enum_variant)]
enum DataOut<T: Message> {
    PubSub {
        service: PubSub<T>,
        publisher: Publisher<ipc::Service, T, ()>,
    },
    Board {
        _service: Board,
        _writer: iceoryx2::port::writer::Writer<ipc::Service, u64>,
        entry: iceoryx2::port::writer::EntryHandleMut<ipc::Service, u64, Slot<T>>,
        counter: std::cell::Cell<u64>,
    },
    Link(std::cell::RefCell<Box<dyn LinkOut>>),
}

/// A producer's side of a topic: the data port and the wake-up notifier.
pub struct Outbox<T: Message> {
    topic: Topic,
    event: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    notifier: Notifier<ipc::Service>,
    known: std::cell::Cell<(usize, usize)>,
    data: DataOut<T>,
}

fn bytes_of<T: Message>(m: &T) -> &[u8] {
    // SAFETY: messages are #[repr(C)] plain old data with explicit padding fields.
    unsafe { std::slice::from_raw_parts(m as *const T as *const u8, std::mem::size_of::<T>()) }
}

impl<T: Message> Outbox<T> {
    /// Publish and wake the consumers. When a consumer has joined or left since the last send,
    /// the ports reconnect first, so a sample or a wake-up is never lost to a late subscriber.
    #[inline]
    pub fn send(&self, msg: T) -> Result<usize> {
        let n = self.post(msg)?;
        self.wake()?;
        Ok(n)
    }

    /// Publish without waking the consumers yet; [`Outbox::wake`] wakes them. For a sample a
    /// consumer reads only after another topic's sample it waits on (the rate setpoint next to
    /// the actuator command): written first, woken after, its wake-up stays off the critical
    /// path. Over a link the datagram is the wake-up: it is sent here, `wake` does nothing.
    #[inline]
    pub fn post(&self, msg: T) -> Result<usize> {
        if let DataOut::Link(u) = &self.data {
            return u.borrow_mut().send(bytes_of(&msg));
        }
        let now = self.consumers();
        if now != self.known.get() {
            self.known.set(now);
            if let DataOut::PubSub { publisher, .. } = &self.data {
                publisher
                    .update_connections()
                    .map_err(|e| anyhow!("connecting on {}: {e:?}", self.topic.name()))?;
            }
            self.notifier
                .update_connections()
                .map_err(|e| anyhow!("connecting on {}: {e:?}", self.topic.name()))?;
        }
        let n = match &self.data {
            DataOut::PubSub { publisher, .. } => publisher
                .send_copy(msg)
                .map_err(|e| anyhow!("send on {}: {e:?}", self.topic.name()))?,
            DataOut::Board { entry, counter, .. } => {
                let c = counter.get().wrapping_add(1).max(1);
                counter.set(c);
                entry.update_with_copy(Slot { written: c, msg });
                now.0
            }
            DataOut::Link(_) => 0,
        };
        Ok(n)
    }

    /// Wake the consumers of what [`Outbox::post`] wrote.
    #[inline]
    pub fn wake(&self) -> Result<()> {
        if let DataOut::Link(_) = &self.data {
            return Ok(());
        }
        self.notifier
            .notify()
            .map_err(|e| anyhow!("notify on {}: {e:?}", self.topic.name()))?;
        Ok(())
    }

    /// Connected consumers: (readers or subscribers, listeners).
    pub fn consumers(&self) -> (usize, usize) {
        let listeners = self.event.dynamic_config().number_of_listeners();
        match &self.data {
            DataOut::Link(u) => {
                let n = u.borrow_mut().consumers();
                (n, n)
            }
            // A board's reader may open a moment after its listener: count listeners, which
            // exist before the consumer reads anything (the board keeps the newest value).
            DataOut::Board { .. } => (listeners, listeners),
            DataOut::PubSub { service, .. } => {
                (service.dynamic_config().number_of_subscribers(), listeners)
            }
        }
    }
}

#[allow(clippy::large_enum_variant)]
enum DataIn<T: Message> {
    PubSub {
        service: PubSub<T>,
        subscriber: Subscriber<ipc::Service, T, ()>,
    },
    Board {
        service: Board,
        _reader: iceoryx2::port::reader::Reader<ipc::Service, u64>,
        entry: iceoryx2::port::reader::EntryHandle<ipc::Service, u64, Slot<T>>,
        last_written: u64,
        /// Which producer incarnation's board this is; the reader follows a restarted
        /// producer to the next one.
        incarnation: u64,
        node: std::rc::Rc<Node<ipc::Service>>,
        deployment: String,
        checked: Instant,
        gone_since: Option<Instant>,
    },
    Link(Box<dyn LinkIn>),
}

impl<T: Message> DataIn<T> {
    /// The next message the port has, before any check: `None` when nothing new is there.
    /// A link datagram of the wrong length is refused and counted here.
    #[inline]
    fn next(&mut self, topic: Topic, rejected: &mut u64) -> Result<Option<T>> {
        match self {
            DataIn::Link(link) => {
                let mut buf = [0u8; 512];
                while let Some(n) = link.try_recv(&mut buf) {
                    if n != std::mem::size_of::<T>() {
                        *rejected += 1;
                        continue;
                    }
                    // SAFETY: a datagram of exactly size_of::<T>() bytes of a POD message.
                    return Ok(Some(unsafe {
                        std::ptr::read_unaligned(buf.as_ptr() as *const T)
                    }));
                }
                Ok(None)
            }
            DataIn::Board {
                service,
                _reader,
                entry,
                last_written,
                incarnation,
                node,
                deployment,
                checked,
                gone_since,
            } => {
                let slot = *entry.get();
                if slot.written != 0 && slot.written != *last_written {
                    *last_written = slot.written;
                    return Ok(Some(slot.msg));
                }
                // Nothing new: every 20 ms, see whether the producer has gone; once it has
                // been gone for FOLLOW_AFTER (not during an ordinary shutdown), look for a
                // restarted one writing the next incarnation's board (opening allocates, so
                // this stays out of the steady state).
                if checked.elapsed() >= Duration::from_millis(20) {
                    *checked = Instant::now();
                    if service.dynamic_config().number_of_writers() > 0 {
                        *gone_since = None;
                    } else if gone_since.get_or_insert(*checked).elapsed() >= FOLLOW_AFTER {
                        if let Some((b, r, e, n)) = readable_board::<T>(
                            node,
                            deployment,
                            topic,
                            *incarnation + 1,
                            Duration::ZERO,
                        )? {
                            (*service, *_reader, *entry, *incarnation) = (b, r, e, n);
                            *last_written = 0;
                            *gone_since = None;
                        }
                    }
                }
                Ok(None)
            }
            DataIn::PubSub { subscriber, .. } => {
                let s = subscriber
                    .receive()
                    .map_err(|e| anyhow!("receive on {}: {e:?}", topic.name()))?;
                Ok(s.map(|s| *s.payload()))
            }
        }
    }
}

/// What an inbox wait ended with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Received<T> {
    Message(T),
    /// Nothing arrived before the timeout.
    Timeout,
    /// SIGINT or SIGTERM.
    Stop,
}

/// A subscriber and its listener.
pub struct Inbox<T: Message> {
    topic: Topic,
    data: DataIn<T>,
    listener: Listener<ipc::Service>,
    last_ts: Option<u64>,
    rejected: u64,
    received_at: Option<Instant>,
    ordered: bool,
    spin: Duration,
    pending: Option<T>,
    spin_yield: bool,
    due: Option<DuePoll>,
}

/// How a consumer of a periodic input polls around the time the next sample is due (real
/// time): block on the event until `lead` before the sample is due (one period after the last
/// one arrived; an earlier sample still wakes it through the event), then poll for it until
/// `window` after it was due, then block again. Bounded CPU: at most `lead + window` of
/// polling per period, none when the input comes early.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DuePoll {
    pub period: Duration,
    pub lead: Duration,
    pub window: Duration,
}

impl<T: Message> Inbox<T> {
    fn new(topic: Topic, data: DataIn<T>, listener: Listener<ipc::Service>) -> Self {
        Inbox {
            topic,
            data,
            listener,
            last_ts: None,
            rejected: 0,
            received_at: None,
            ordered: true,
            spin: Duration::ZERO,
            pending: None,
            spin_yield: true,
            due: None,
        }
    }

    /// The next valid pending sample, without blocking.
    #[inline]
    pub fn try_next(&mut self) -> Result<Option<T>> {
        if let Some(m) = self.pending.take() {
            return Ok(Some(m));
        }
        while let Some(m) = self.data.next(self.topic, &mut self.rejected)? {
            if self.accept(&m) {
                return Ok(Some(m));
            }
        }
        Ok(None)
    }

    /// Something new is pending (cheap: for polling).
    #[inline]
    fn has_pending(&self) -> bool {
        match &self.data {
            DataIn::Board {
                entry,
                last_written,
                ..
            } => {
                let w = entry.get().written;
                w != 0 && w != *last_written
            }
            DataIn::PubSub { subscriber, .. } => subscriber.has_samples().unwrap_or(false),
            DataIn::Link(_) => true,
        }
    }

    /// The boundary check of every transport: refuse (and count) a sample with a non-finite
    /// field or, on an ordered inbox, a timestamp going backwards; note the arrival of the rest.
    #[inline]
    fn accept(&mut self, m: &T) -> bool {
        if !m.is_finite() || (self.ordered && self.last_ts.is_some_and(|t| m.timestamp_ns() < t)) {
            self.rejected += 1;
            return false;
        }
        self.last_ts = Some(m.timestamp_ns());
        self.received_at = Some(Instant::now());
        true
    }

    /// Drain everything pending and return the newest valid sample.
    #[inline]
    pub fn latest(&mut self) -> Result<Option<T>> {
        let mut last = None;
        while let Some(m) = self.try_next()? {
            last = Some(m);
        }
        Ok(last)
    }

    /// Block until the next valid sample, the timeout, or a stop request.
    #[inline]
    pub fn wait_next(&mut self, timeout: Duration) -> Result<Received<T>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(m) = self.try_next()? {
                return Ok(Received::Message(m));
            }
            if stop_requested() {
                return Ok(Received::Stop);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(Received::Timeout);
            }
            // Wake on the producer's notification (or after at most 100 ms to look at the
            // stop flag); drain the notifications so the next wait blocks again.
            if let DataIn::Link(u) = &mut self.data {
                u.wait((deadline - Instant::now().min(deadline)).min(Duration::from_millis(100)));
                continue;
            }
            // A periodic input that is due soon: block until shortly before, then poll.
            if let (Some(dp), Some(last)) = (self.due, self.received_at) {
                let due = last + dp.period;
                let poll_from = due.checked_sub(dp.lead).unwrap_or(due);
                let poll_until = (due + dp.window).min(deadline);
                let now = Instant::now();
                if now < poll_from {
                    self.block_on_event((poll_from - now).min(Duration::from_millis(100)))?;
                    continue;
                }
                if now < poll_until {
                    if let Some(m) = self.poll_until(poll_until)? {
                        return Ok(Received::Message(m));
                    }
                }
            }
            // A producer that is about to answer usually does so within a few microseconds:
            // poll for a bounded time first (SPIN), then block on the event.
            if !self.spin.is_zero() {
                if let Some(m) = self.poll_until(Instant::now() + self.spin)? {
                    return Ok(Received::Message(m));
                }
            }
            let slice = (deadline - Instant::now().min(deadline)).min(Duration::from_millis(100));
            self.block_on_event(slice)?;
        }
    }

    /// Poll (yielding the CPU between polls, unless told not to) until something is pending
    /// or `until` passes; then take the next valid sample, if any.
    #[inline]
    fn poll_until(&mut self, until: Instant) -> Result<Option<T>> {
        while Instant::now() < until {
            if self.has_pending() {
                break;
            }
            if self.spin_yield {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
        self.try_next()
    }

    /// Block until the producer's notification arrives or `timeout` passes. The notifications
    /// delivered so far are drained first, non-blocking, then the data port is looked at once
    /// more (a sample written before the drain is seen there, one written after wakes the
    /// poll): so the drain is done when a process goes to sleep, not on the critical path
    /// after it wakes (shared memory needs no system call to read the sample). The listener's
    /// socket is waited on with `ppoll`: iceoryx2's own `timed_wait` switches the socket to
    /// blocking, sets SO_RCVTIMEO and switches back on every call, four system calls more per
    /// wake-up than this. A signal (SIGINT/SIGTERM) ends the wait early.
    #[inline]
    fn block_on_event(&self, timeout: Duration) -> Result<()> {
        match self.listener.try_wait(|_| {}) {
            Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(anyhow!("wait on {}: {e:?}", self.topic.name())),
        }
        if self.pending.is_some() || self.has_pending() {
            return Ok(());
        }
        // SAFETY: the descriptor belongs to the listener, which outlives this call.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut fds = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        unsafe { libc::ppoll(&mut fds, 1, &ts, std::ptr::null()) };
        Ok(())
    }

    /// Block until a valid sample satisfies `pred` (older ones are dropped).
    pub fn wait_for(
        &mut self,
        timeout: Duration,
        pred: impl Fn(&T) -> bool,
    ) -> Result<Received<T>> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.wait_next(left)? {
                Received::Message(m) if pred(&m) => return Ok(Received::Message(m)),
                Received::Message(_) => continue,
                other => return Ok(other),
            }
        }
    }

    /// Accept samples whose timestamps are not ordered (a topic with several publishers, such
    /// as `health`).
    pub fn unordered(mut self) -> Self {
        self.ordered = false;
        self
    }

    /// Poll for up to `spin` before blocking on the event (lockstep consumers whose input is
    /// due within microseconds). Bounded CPU: at most `spin` per wait.
    pub fn with_spin(mut self, spin: Duration) -> Self {
        self.spin = spin;
        self
    }

    /// Poll around the time a periodic input is due ([`DuePoll`]; iceoryx2 only).
    pub fn with_due_poll(mut self, due: Option<DuePoll>) -> Self {
        self.due = due;
        self
    }

    /// Busy-poll without yielding the CPU (only where each process has a core of its own).
    pub fn spin_without_yield(mut self) -> Self {
        self.spin_yield = false;
        self
    }

    /// Connected publishers of this topic.
    pub fn producers(&self) -> usize {
        match &self.data {
            DataIn::PubSub { service, .. } => service.dynamic_config().number_of_publishers(),
            DataIn::Board { service, .. } => service.dynamic_config().number_of_writers(),
            DataIn::Link(_) => 0,
        }
    }

    /// Block until a valid sample satisfying `pred` is pending, without consuming it from the
    /// caller's point of view: it is kept and returned again by the next `try_next`/`latest`.
    pub fn peek_for(
        &mut self,
        timeout: Duration,
        pred: impl Fn(&T) -> bool,
    ) -> Result<Received<T>> {
        let r = self.wait_for(timeout, pred)?;
        if let Received::Message(m) = r {
            self.pending = Some(m);
        }
        Ok(r)
    }

    /// Samples refused so far (non-finite or going back in time).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Time since the last valid sample arrived.
    pub fn age(&self) -> Option<Duration> {
        self.received_at.map(|t| t.elapsed())
    }
}

fn stop_flag() -> &'static Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Install the SIGINT/SIGTERM handlers (once per process).
pub fn install_signal_handlers() -> Result<()> {
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(stop_flag()))
            .context("installing a signal handler")?;
    }
    Ok(())
}

/// True once SIGINT or SIGTERM arrived.
#[inline]
pub fn stop_requested() -> bool {
    stop_flag().load(Ordering::Relaxed)
}

/// Ask this process's own loops to stop (as a signal would).
pub fn request_stop() {
    stop_flag().store(true, Ordering::Relaxed);
}

/// Wait (start-up only, bounded) until `ready()` holds; checks every millisecond.
pub fn wait_until(what: &str, timeout: Duration, ready: impl Fn() -> bool) -> Result<()> {
    let deadline = Instant::now() + timeout;
    while !ready() {
        if stop_requested() {
            anyhow::bail!("stopped while waiting for {what}");
        }
        if Instant::now() >= deadline {
            anyhow::bail!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}

/// Resident memory of this process [KiB] (Linux /proc/self/statm).
pub fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| {
            s.split_whitespace()
                .nth(1)
                .and_then(|x| x.parse::<u64>().ok())
        })
        .map(|pages| pages * 4)
        .unwrap_or(0)
}
