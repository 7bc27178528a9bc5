//! Snapshots for observers (module doc of [`super`], Snapshots): the changed bodies, every
//! object and `On` relation, chunked under [`SNAPSHOT_BUDGET_BYTES`].

use super::{World, SNAPSHOT_BUDGET_BYTES};
use capmesh_protocol::graph::{Edge, Relation};
use capmesh_protocol::messages::driver_to_robot::Snapshot;
use capmesh_protocol::wire::{self, Message};

pub(super) fn snapshot_len(s: &Snapshot) -> usize {
    wire::encode(&Message::Snapshot(s.clone()))
        .map(|b| b.len())
        .unwrap_or(usize::MAX / 4)
}

impl World {
    /// Bodies or objects changed since the last [`World::snapshots`].
    pub fn has_changes(&self) -> bool {
        !self.dirty.is_empty() || self.objects_dirty
    }

    /// Marks every body and the objects as changed, so that the next snapshot carries the
    /// whole world (for an observer that joined late).
    pub fn touch_all(&mut self) {
        self.dirty.extend(self.robots.keys().cloned());
        self.objects_dirty = true;
    }

    /// The whole world as snapshots (every body, every object), for one observer; what has
    /// changed since the last [`World::snapshots`] stays to be published.
    pub fn full_snapshots(&mut self, max_bodies_per_msg: usize) -> Vec<Snapshot> {
        let saved = (self.dirty.clone(), self.objects_dirty);
        self.touch_all();
        let out = self.snapshots(max_bodies_per_msg);
        (self.dirty, self.objects_dirty) = saved;
        out
    }

    /// The bodies that changed since the last call, with every object and `On` relation,
    /// in messages that each stay under [`SNAPSHOT_BUDGET_BYTES`] and carry at most
    /// `max_bodies_per_msg` bodies (0 counts as 1). Always at least one.
    pub fn snapshots(&mut self, max_bodies_per_msg: usize) -> Vec<Snapshot> {
        let max_bodies = max_bodies_per_msg.max(1);
        let empty = Snapshot {
            sim_time_s: self.now_s(),
            bodies: Vec::new(),
            objects: Vec::new(),
            relations: Vec::new(),
        };
        let base = snapshot_len(&empty);
        // Varint lengths may grow by a few bytes as a chunk fills.
        let slack = 16;
        let mut chunks = Vec::new();
        let mut cur = empty.clone();
        let mut cur_len = base;
        let flush = |chunks: &mut Vec<Snapshot>, cur: &mut Snapshot, cur_len: &mut usize| {
            chunks.push(std::mem::replace(cur, empty.clone()));
            *cur_len = base;
        };
        let is_empty =
            |s: &Snapshot| s.bodies.is_empty() && s.objects.is_empty() && s.relations.is_empty();
        for o in self.objects.values() {
            let one = Snapshot {
                objects: vec![o.clone()],
                ..empty.clone()
            };
            let len = snapshot_len(&one) - base;
            if cur_len + len + slack > SNAPSHOT_BUDGET_BYTES && !is_empty(&cur) {
                flush(&mut chunks, &mut cur, &mut cur_len);
            }
            cur.objects.push(o.clone());
            cur_len += len;
        }
        for (from, to) in &self.on {
            let Ok(e) = Edge::objects(Relation::On, from, to) else {
                continue;
            };
            let one = Snapshot {
                relations: vec![e.clone()],
                ..empty.clone()
            };
            let len = snapshot_len(&one) - base;
            if cur_len + len + slack > SNAPSHOT_BUDGET_BYTES && !is_empty(&cur) {
                flush(&mut chunks, &mut cur, &mut cur_len);
            }
            cur.relations.push(e);
            cur_len += len;
        }
        let dirty = std::mem::take(&mut self.dirty);
        for id in dirty {
            let Some(b) = self.body(&id) else { continue };
            let one = Snapshot {
                bodies: vec![b.clone()],
                ..empty.clone()
            };
            let len = snapshot_len(&one) - base;
            if (cur.bodies.len() >= max_bodies || cur_len + len + slack > SNAPSHOT_BUDGET_BYTES)
                && !is_empty(&cur)
            {
                flush(&mut chunks, &mut cur, &mut cur_len);
            }
            cur.bodies.push(b);
            cur_len += len;
        }
        if !is_empty(&cur) || chunks.is_empty() {
            chunks.push(cur);
        }
        self.objects_dirty = false;
        chunks
    }
}
