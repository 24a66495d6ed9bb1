//! The reader thread between a frame source and the learner.

use super::*;

/// The reader thread: decodes the source into a bounded queue, each item with the instant it was
/// read (for latencies). `blocking`: wait at a full queue (else drop the item, counted). The
/// queue's receiving end goes to the one thread that consumes it.
pub(super) struct Reader {
    pub(super) read: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<()>,
}

impl Reader {
    pub(super) fn spawn(
        mut source: Box<dyn FrameSource>,
        queue: usize,
        blocking: bool,
        period: Option<Duration>,
        max_items: Option<u64>,
    ) -> (Receiver<(Item, Instant)>, Reader) {
        let (tx, rx) = mpsc::sync_channel::<(Item, Instant)>(queue);
        let read = Arc::new(AtomicU64::new(0));
        let dropped = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let handle = {
            let (read, dropped, stop) = (read.clone(), dropped.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut tick = Instant::now();
                let mut n = 0u64;
                while !stop.load(Ordering::Relaxed) && max_items.is_none_or(|m| n < m) {
                    if let Some(p) = period {
                        let now = Instant::now();
                        if tick > now {
                            std::thread::sleep(tick - now);
                        }
                        tick += p;
                    }
                    let Some(item) = source.next_item() else { break };
                    n += 1;
                    read.fetch_add(1, Ordering::Relaxed);
                    let msg = (item, Instant::now());
                    if blocking {
                        if tx.send(msg).is_err() {
                            break;
                        }
                    } else {
                        match tx.try_send(msg) {
                            Ok(()) => {}
                            Err(TrySendError::Full(_)) => {
                                dropped.fetch_add(1, Ordering::Relaxed);
                            }
                            Err(TrySendError::Disconnected(_)) => break,
                        }
                    }
                }
            })
        };
        (rx, Reader { read, dropped, stop, handle })
    }

    /// Stops the reader (its queue's receiver must be dropped already); waits for it when the
    /// source ended by itself (an interrupted reader may be blocked in a read and is left to the
    /// process's exit). Returns the items read.
    pub(super) fn finish(self, interrupted: bool) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        let Reader { read, handle, .. } = self;
        if !interrupted && handle.join().is_err() {
            tracing::error!("the frame reader thread panicked");
        }
        read.load(Ordering::Relaxed)
    }
}

pub(super) fn reader_dropped(r: &Reader) -> u64 {
    r.dropped.load(Ordering::Relaxed)
}
