//! The tf tree of a bag (`/tf` and `/tf_static`): each frame's parent and
//! the transform to it over time, looked up at a cloud's stamp
//! (translation interpolated linearly, rotation by slerp; no
//! extrapolation beyond the first and last transform, as tf2).

use std::collections::HashMap;

use glam::{DMat4, DQuat, DVec3};

use crate::msg::TransformStamped;

/// One edge of the tree: `parent_from_child` at stamps (ns), sorted.
#[derive(Clone, Debug, Default)]
struct Edge {
    parent: String,
    /// Static transforms hold for every stamp.
    static_: Option<(DVec3, DQuat)>,
    samples: Vec<(i64, DVec3, DQuat)>,
}

/// Every transform of a bag, keyed by child frame (a frame has one parent).
#[derive(Clone, Debug, Default)]
pub struct TfTree {
    edges: HashMap<String, Edge>,
    sorted: bool,
}

fn strip(frame: &str) -> &str {
    // tf2 ignores a leading slash (ROS 1 style frame names).
    frame.strip_prefix('/').unwrap_or(frame)
}

impl TfTree {
    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }

    /// Adds a transform; `is_static` for `/tf_static`. A child given a
    /// second, different parent is an error (not a tree).
    pub fn add(&mut self, t: &TransformStamped, is_static: bool) -> Result<(), String> {
        let parent = strip(&t.header.frame_id).to_string();
        let child = strip(&t.child_frame_id).to_string();
        let [x, y, z] = t.translation;
        let [qx, qy, qz, qw] = t.rotation;
        let q = DQuat::from_xyzw(qx, qy, qz, qw);
        if !q.is_finite() || q.length_squared() == 0.0 || ![x, y, z].iter().all(|v| v.is_finite()) {
            return Err(format!(
                "transform {parent:?} -> {child:?} at {} s is not finite or has a zero quaternion",
                t.header.stamp.seconds()
            ));
        }
        let q = q.normalize();
        let edge = self.edges.entry(child.clone()).or_insert_with(|| Edge {
            parent: parent.clone(),
            ..Edge::default()
        });
        if edge.parent != parent {
            return Err(format!(
                "frame {child:?} has two parents, {:?} and {parent:?}",
                edge.parent
            ));
        }
        let v = DVec3::new(x, y, z);
        if is_static {
            edge.static_ = Some((v, q));
        } else {
            edge.samples.push((t.header.stamp.nanoseconds(), v, q));
            self.sorted = false;
        }
        Ok(())
    }

    fn sort(&mut self) {
        if !self.sorted {
            for e in self.edges.values_mut() {
                e.samples.sort_by_key(|s| s.0);
            }
            self.sorted = true;
        }
    }

    /// The root of the tree `frame` is in (the frame itself if it has no
    /// parent).
    pub fn root_of(&self, frame: &str) -> String {
        let mut f = strip(frame);
        let mut steps = 0;
        while let Some(e) = self.edges.get(f) {
            f = &e.parent;
            steps += 1;
            if steps > self.edges.len() {
                break; // a cycle: lookups report it
            }
        }
        f.to_string()
    }

    fn edge_at(&self, child: &str, e: &Edge, stamp: i64) -> Result<DMat4, String> {
        if let Some((v, q)) = e.static_ {
            return Ok(DMat4::from_rotation_translation(q, v));
        }
        let s = &e.samples;
        let i = s.partition_point(|x| x.0 < stamp);
        if i < s.len() && s[i].0 == stamp {
            return Ok(DMat4::from_rotation_translation(s[i].2, s[i].1));
        }
        if i == 0 || i == s.len() {
            let span = match (s.first(), s.last()) {
                (Some(a), Some(b)) => format!(
                    "transforms {:?} -> {child:?} span {:.9} .. {:.9} s",
                    e.parent,
                    a.0 as f64 * 1e-9,
                    b.0 as f64 * 1e-9
                ),
                _ => format!("no transform {:?} -> {child:?}", e.parent),
            };
            return Err(format!("{span}; would need extrapolation"));
        }
        let (t0, v0, q0) = s[i - 1];
        let (t1, v1, q1) = s[i];
        let a = (stamp - t0) as f64 / (t1 - t0) as f64;
        let v = v0.lerp(v1, a);
        let q = q0.slerp(q1, a).normalize();
        Ok(DMat4::from_rotation_translation(q, v))
    }

    /// `ancestor_from_frame` for each ancestor of `frame`, nearest first
    /// (the frame itself with the identity first).
    fn chain(&self, frame: &str, stamp: i64) -> Result<Vec<(String, DMat4)>, String> {
        let mut out = vec![(strip(frame).to_string(), DMat4::IDENTITY)];
        let mut f = strip(frame).to_string();
        let mut acc = DMat4::IDENTITY;
        while let Some(e) = self.edges.get(&f) {
            acc = self.edge_at(&f, e, stamp)? * acc;
            f = e.parent.clone();
            if out.iter().any(|(g, _)| *g == f) {
                return Err(format!("the tf tree has a cycle through {f:?}"));
            }
            out.push((f.clone(), acc));
        }
        Ok(out)
    }

    /// `fixed_from_frame` at `stamp` (ns).
    pub fn lookup(&mut self, fixed: &str, frame: &str, stamp: i64) -> Result<DMat4, String> {
        self.sort();
        let fixed = strip(fixed);
        let frame = strip(frame);
        if !self.edges.contains_key(frame) && !self.edges.values().any(|e| e.parent == frame) {
            return Err(format!("frame {frame:?} is in no transform"));
        }
        let up = self.chain(frame, stamp)?;
        let down = self.chain(fixed, stamp)?;
        // The lowest common ancestor: fixed_from_frame = (lca_from_fixed)^-1 lca_from_frame.
        for (ancestor, lca_from_frame) in &up {
            if let Some((_, lca_from_fixed)) = down.iter().find(|(g, _)| g == ancestor) {
                return Ok(lca_from_fixed.inverse() * *lca_from_frame);
            }
        }
        Err(format!(
            "{fixed:?} and {frame:?} are in different trees (roots {:?} and {:?})",
            down.last().map_or("", |r| r.0.as_str()),
            up.last().map_or("", |r| r.0.as_str())
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Header, Time};

    fn tf(parent: &str, child: &str, ns: i64, t: [f64; 3], yaw: f64) -> TransformStamped {
        let q = DQuat::from_rotation_z(yaw);
        TransformStamped {
            header: Header {
                stamp: Time {
                    sec: (ns / 1_000_000_000) as i32,
                    nanosec: (ns % 1_000_000_000) as u32,
                },
                frame_id: parent.into(),
            },
            child_frame_id: child.into(),
            translation: t,
            rotation: [q.x, q.y, q.z, q.w],
        }
    }

    #[test]
    fn interpolates_through_a_chain() {
        let mut tree = TfTree::default();
        tree.add(&tf("map", "base", 0, [0.0, 0.0, 0.0], 0.0), false)
            .unwrap();
        tree.add(
            &tf("map", "base", 1_000_000_000, [2.0, 0.0, 0.0], 1.0),
            false,
        )
        .unwrap();
        tree.add(&tf("base", "velo", 0, [0.0, 0.0, 1.5], 0.0), true)
            .unwrap();
        assert_eq!(tree.root_of("velo"), "map");
        let m = tree.lookup("map", "velo", 500_000_000).unwrap();
        let expected = DMat4::from_rotation_translation(
            DQuat::from_rotation_z(0.5),
            DVec3::new(1.0, 0.0, 0.0),
        ) * DMat4::from_translation(DVec3::new(0.0, 0.0, 1.5));
        assert!(m.abs_diff_eq(expected, 1e-12), "{m:?}");
        // base_from_velo via the common ancestor.
        let b = tree.lookup("base", "velo", 500_000_000).unwrap();
        assert!(b.abs_diff_eq(DMat4::from_translation(DVec3::new(0.0, 0.0, 1.5)), 1e-12));
        assert!(tree.lookup("map", "velo", 2_000_000_000).is_err());
        assert!(tree.lookup("map", "camera", 0).is_err());
        assert!(
            tree.add(&tf("odom", "base", 0, [0.0; 3], 0.0), false)
                .is_err()
        );
    }
}
