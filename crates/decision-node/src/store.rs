//! The engine's bounded memory (docs/decision-node.md, "Memory stays
//! bounded"): one insertion-ordered map type capped at `node.decision_memory`
//! entries, the oldest forgotten first ([`Bounded`]), used for the decisions
//! feedback may refer to and for the per-scene state ([`Scenes`]: sensing
//! budget, outstanding sense verdict, stored probes, persisted latent), whose
//! stored probes are capped at `node.decision_memory` over all scenes too.

use std::collections::{HashMap, VecDeque};
use std::hash::Hash;

use outcome_head::{Gaussian, Outcome};

use crate::msg::ACTION_DIM;

/// A map that keeps at most `cap` insertions: each insertion is queued, and
/// beyond `cap` queued insertions the oldest is dropped, removing its entry
/// unless the key was inserted again since (a re-inserted key is forgotten
/// when its latest insertion is the oldest).
#[derive(Debug, Clone)]
pub struct Bounded<K, V> {
    map: HashMap<K, (V, u64)>,
    order: VecDeque<(K, u64)>,
    generation: u64,
    cap: usize,
}

impl<K: Copy + Eq + Hash, V> Bounded<K, V> {
    /// An empty map keeping at most `cap` insertions (`cap >= 1`).
    pub fn new(cap: usize) -> Self {
        Self { map: HashMap::new(), order: VecDeque::new(), generation: 0, cap: cap.max(1) }
    }

    /// Inserts (or replaces) `key`, then forgets the oldest insertions beyond the cap.
    pub fn insert(&mut self, key: K, value: V) {
        self.generation += 1;
        self.map.insert(key, (value, self.generation));
        self.order.push_back((key, self.generation));
        self.evict();
    }

    /// The entry of `key`, inserted with `V::default()` (a new insertion,
    /// which may forget the oldest) when absent.
    pub fn get_or_default(&mut self, key: K) -> &mut V
    where
        V: Default,
    {
        if !self.map.contains_key(&key) {
            self.insert(key, V::default());
        }
        &mut self.map.entry(key).or_insert_with(|| (V::default(), 0)).0
    }

    fn evict(&mut self) {
        while self.order.len() > self.cap {
            if let Some((old, generation)) = self.order.pop_front()
                && self.map.get(&old).is_some_and(|(_, g)| *g == generation)
            {
                self.map.remove(&old);
            }
        }
    }

    /// The entry of `key`.
    pub fn get(&self, key: &K) -> Option<&V> {
        self.map.get(key).map(|(v, _)| v)
    }

    /// The entry of `key`, mutable.
    pub fn get_mut(&mut self, key: &K) -> Option<&mut V> {
        self.map.get_mut(key).map(|(v, _)| v)
    }

    /// Entries held.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether no entry is held.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }
}

/// One assimilated probe, kept for re-assimilation from a new prior.
#[derive(Debug, Clone, Copy)]
pub struct Probe {
    /// The decision it executed (its seq is the update's ChaCha20 stream).
    pub decision_seq: u64,
    /// The executed action.
    pub action: [f32; ACTION_DIM],
    /// What happened.
    pub outcome: Outcome,
}

/// What the engine keeps per scene.
#[derive(Debug, Clone, Default)]
pub struct SceneState {
    /// Sense verdicts issued.
    pub sense_used: u32,
    /// Seq of the sense verdict awaiting its `SENSE_RESPONSE`.
    pub outstanding_sense: Option<u64>,
    /// Stored probes in arrival order.
    pub probes: VecDeque<Probe>,
    /// The persisted latent and the number of probes it carries.
    pub persisted: Option<(Gaussian, u32)>,
}

/// The per-scene store: at most `cap` scenes (the oldest forgotten first)
/// and `cap` stored probes over all scenes (the oldest first).
#[derive(Debug, Clone)]
pub struct Scenes {
    scenes: Bounded<u64, SceneState>,
    probe_order: VecDeque<(u64, u64)>,
    cap: usize,
}

impl Scenes {
    /// An empty store for `cap` scenes and `cap` probes.
    pub fn new(cap: usize) -> Self {
        Self { scenes: Bounded::new(cap), probe_order: VecDeque::new(), cap: cap.max(1) }
    }

    /// The scene's state, if it has one.
    pub fn get(&self, scene: u64) -> Option<&SceneState> {
        self.scenes.get(&scene)
    }

    /// The scene's state, mutable, if it has one.
    pub fn get_mut(&mut self, scene: u64) -> Option<&mut SceneState> {
        self.scenes.get_mut(&scene)
    }

    /// The scene's state, created (and the oldest scene forgotten beyond the cap) when absent.
    pub fn scene_mut(&mut self, scene: u64) -> &mut SceneState {
        self.scenes.get_or_default(scene)
    }

    /// Sense verdicts left to the scene out of `budget`.
    pub fn sense_left(&self, scene: u64, budget: u32) -> u32 {
        budget.saturating_sub(self.get(scene).map_or(0, |s| s.sense_used))
    }

    /// Counts a sense verdict `seq` for the scene; it is outstanding until its `SENSE_RESPONSE`.
    pub fn use_sense(&mut self, scene: u64, seq: u64) {
        let state = self.scene_mut(scene);
        state.sense_used += 1;
        state.outstanding_sense = Some(seq);
    }

    /// Stores an assimilated probe; beyond the cap over all scenes the oldest is forgotten.
    pub fn store_probe(&mut self, scene: u64, probe: Probe) {
        self.scene_mut(scene).probes.push_back(probe);
        self.probe_order.push_back((scene, probe.decision_seq));
        while self.probe_order.len() > self.cap {
            if let Some((old_scene, old_seq)) = self.probe_order.pop_front()
                && let Some(state) = self.scenes.get_mut(&old_scene)
                && state.probes.front().is_some_and(|p| p.decision_seq == old_seq)
            {
                state.probes.pop_front();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_oldest_insertion_is_forgotten_first() {
        let mut b = Bounded::new(2);
        b.insert(1, "a");
        b.insert(2, "b");
        b.insert(3, "c");
        assert_eq!((b.get(&1), b.get(&2), b.get(&3)), (None, Some(&"b"), Some(&"c")));
        // A re-inserted key lives as long as its latest insertion.
        b.insert(2, "B");
        b.insert(4, "d");
        assert_eq!((b.get(&2), b.get(&3), b.get(&4)), (Some(&"B"), None, Some(&"d")));
        b.insert(5, "e");
        assert_eq!((b.get(&2), b.get(&4), b.get(&5)), (None, Some(&"d"), Some(&"e")));
        assert_eq!(b.len(), 2);
        // get_or_default inserts only when absent.
        let mut c: Bounded<u64, u32> = Bounded::new(2);
        *c.get_or_default(7) += 1;
        *c.get_or_default(7) += 1;
        *c.get_or_default(8) += 1;
        assert_eq!((c.get(&7), c.get(&8)), (Some(&2), Some(&1)));
        *c.get_or_default(9) += 1;
        assert_eq!(c.get(&7), None);
    }

    #[test]
    fn scenes_and_probes_are_capped() {
        let probe = |seq| Probe {
            decision_seq: seq,
            action: [0.0; ACTION_DIM],
            outcome: Outcome { success: true, margin: 0.0, slip: 0.0 },
        };
        let mut s = Scenes::new(2);
        s.use_sense(1, 10);
        assert_eq!(s.sense_left(1, 1), 0);
        assert_eq!(s.sense_left(2, 1), 1);
        s.store_probe(2, probe(20));
        s.store_probe(2, probe(21));
        s.store_probe(2, probe(22));
        let seqs: Vec<u64> = s.get(2).unwrap().probes.iter().map(|p| p.decision_seq).collect();
        assert_eq!(seqs, vec![21, 22]);
        s.scene_mut(3);
        assert!(s.get(1).is_none(), "the oldest scene is forgotten");
        assert!(s.get(2).is_some() && s.get(3).is_some());
    }
}
