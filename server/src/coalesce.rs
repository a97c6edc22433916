//! Parallel reads of one sweep's cells share one database read (issue 28: 200 parallel
//! reads of a 20,000-collision map queued 200 identical queries; 142 of them were told
//! 503). Never stale: a reader only takes a result whose read *started after it
//! arrived*; readers that arrive while a read runs wait, and the first of them starts the
//! next one for all of them. So any number of parallel readers cost at most two reads.

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

struct Slot<T> {
    /// The number of the next read to start.
    next: AtomicU64,
    /// The newest result and the number of the read that made it.
    last: tokio::sync::Mutex<Option<(u64, Arc<T>)>>,
}

pub struct Coalesce<K, T> {
    slots: Mutex<HashMap<K, Arc<Slot<T>>>>,
}

impl<K, T> Default for Coalesce<K, T> {
    fn default() -> Self {
        Coalesce { slots: Mutex::new(HashMap::new()) }
    }
}

impl<K: std::hash::Hash + Eq + Clone, T> Coalesce<K, T> {
    /// The value for `key` from a `read` that started after this call did (its own, or
    /// one it shares). `None` (not found) and errors are not shared.
    pub async fn get<E, F, Fut>(&self, key: K, read: F) -> Result<Option<Arc<T>>, E>
    where
        F: FnOnce() -> Fut,
        Fut: Future<Output = Result<Option<T>, E>>,
    {
        let slot = {
            let mut slots = self.slots.lock().expect("no panic holds the slots");
            slots
                .entry(key.clone())
                .or_insert_with(|| Arc::new(Slot { next: AtomicU64::new(0), last: tokio::sync::Mutex::new(None) }))
                .clone()
        };
        let wanted = slot.next.load(Ordering::SeqCst);
        let got = {
            let mut last = slot.last.lock().await;
            match &*last {
                Some((n, v)) if *n >= wanted => Ok(Some(v.clone())),
                _ => {
                    let n = slot.next.fetch_add(1, Ordering::SeqCst);
                    match read().await {
                        Ok(Some(v)) => {
                            let v = Arc::new(v);
                            *last = Some((n, v.clone()));
                            Ok(Some(v))
                        }
                        other => other.map(|o| o.map(Arc::new)),
                    }
                }
            }
        };
        // The slot goes once no one else holds it (a later reader makes a new one).
        let mut slots = self.slots.lock().expect("no panic holds the slots");
        if Arc::strong_count(&slot) == 2 {
            slots.remove(&key);
        }
        got
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    #[tokio::test]
    async fn parallel_readers_share_reads_and_never_see_an_older_one() {
        let c = Arc::new(Coalesce::<i64, usize>::default());
        let reads = Arc::new(AtomicUsize::new(0));
        let mut tasks = Vec::new();
        for _ in 0..100 {
            let (c, reads) = (c.clone(), reads.clone());
            tasks.push(tokio::spawn(async move {
                c.get(1, || async move {
                    let n = reads.fetch_add(1, Ordering::SeqCst);
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                    Ok::<_, ()>(Some(n))
                })
                .await
                .unwrap()
                .unwrap()
            }));
        }
        for t in tasks {
            t.await.unwrap();
        }
        let n = reads.load(Ordering::SeqCst);
        assert!((1..=2).contains(&n), "100 parallel readers, {n} reads");
        // A reader after them all gets a read of its own: nothing older.
        let r = c.get(1, || async { Ok::<_, ()>(Some(99)) }).await.unwrap().unwrap();
        assert_eq!(*r, 99);
        assert!(c.slots.lock().unwrap().is_empty(), "no slot kept once no one reads");
        // Not found is not shared, and the next reader reads again.
        assert!(c.get(2, || async { Ok::<_, ()>(None) }).await.unwrap().is_none());
    }
}
