//! Where the [`crate::Logger`] draws what has no place of its own: the nodes of a team's
//! graph layers and the cells of the Fig. 14 matrices.
//!
//! Graph nodes get explicit positions (the blueprint turns the graph view's forces off), laid
//! out so that no two labels overlap at any zoom: rerun's graph view draws a labelled node as
//! its label, and scales labels with the scene, so labels that are apart in scene units stay
//! apart on screen. A label's size is estimated generously ([`label_size`]); columns are as
//! wide as the widest label of the layer plus a gap, rows as tall as a label plus a gap.
//!
//! - The robot layer: one column per robot (tower members bottom first, then by id), the
//!   robot on top, its components below it, in their order.
//! - The job layer: a tree by `on` / `in` (what rests on or in what): the ground at the
//!   bottom, tables and places above it, boxes above what they rest on; an object on
//!   nothing (a box in a gripper) stands beside the tree, one level up.
//! - The cross layer (components and the objects they touch or see): components in a column
//!   on the left, objects on the right.

use std::collections::{BTreeMap, BTreeSet};

/// The width of one character of a label, in scene units, at least (egui's default font is
/// about 6.5 points per character at zoom 1).
pub const CHAR_WIDTH: f32 = 7.0;
/// The height of a label, in scene units, at least.
pub const LABEL_HEIGHT: f32 = 20.0;
/// Free space between two labels side by side, in scene units.
pub const GAP_X: f32 = 28.0;
/// Free space between two rows of labels, in scene units.
pub const GAP_Y: f32 = 24.0;

/// The size a label takes on screen at zoom 1, estimated: `[width, height]`.
pub fn label_size(label: &str) -> [f32; 2] {
    [
        label.chars().count() as f32 * CHAR_WIDTH + 16.0,
        LABEL_HEIGHT,
    ]
}

/// The box a label centred on `pos` covers: `([min_x, min_y], [max_x, max_y])`.
pub fn label_box(label: &str, pos: [f32; 2]) -> ([f32; 2], [f32; 2]) {
    let [w, h] = label_size(label);
    (
        [pos[0] - w / 2.0, pos[1] - h / 2.0],
        [pos[0] + w / 2.0, pos[1] + h / 2.0],
    )
}

/// Whether two labels centred at their positions overlap.
pub fn labels_overlap(a: (&str, [f32; 2]), b: (&str, [f32; 2])) -> bool {
    let (a0, a1) = label_box(a.0, a.1);
    let (b0, b1) = label_box(b.0, b.1);
    a0[0] < b1[0] && b0[0] < a1[0] && a0[1] < b1[1] && b0[1] < a1[1]
}

/// The first pair of labels (by index) that overlap, if any.
pub fn first_overlap(labels: &[(String, [f32; 2])]) -> Option<(usize, usize)> {
    for i in 0..labels.len() {
        for j in i + 1..labels.len() {
            if labels_overlap((&labels[i].0, labels[i].1), (&labels[j].0, labels[j].1)) {
                return Some((i, j));
            }
        }
    }
    None
}

fn widest<'a>(labels: impl IntoIterator<Item = &'a str>) -> f32 {
    labels
        .into_iter()
        .map(|l| label_size(l)[0])
        .fold(0.0, f32::max)
}

fn row_step() -> f32 {
    LABEL_HEIGHT + GAP_Y
}

/// The robot layer: `robots` in column order, each with the labels of its components in
/// order; `robot_labels` and `component_labels` the labels drawn. Returns the position of
/// every robot and of every component (`[robot][component]`).
pub fn robot_layer(
    robot_labels: &[String],
    component_labels: &[Vec<String>],
) -> (Vec<[f32; 2]>, Vec<Vec<[f32; 2]>>) {
    let column = widest(
        robot_labels
            .iter()
            .chain(component_labels.iter().flatten())
            .map(String::as_str),
    ) + GAP_X;
    let robots = (0..robot_labels.len())
        .map(|i| [i as f32 * column, 0.0])
        .collect();
    let components = component_labels
        .iter()
        .enumerate()
        .map(|(i, comps)| {
            (0..comps.len())
                .map(|k| [i as f32 * column, (k + 1) as f32 * row_step()])
                .collect()
        })
        .collect();
    (robots, components)
}

/// The job layer: `labels` of the objects (by id) and `rests_on` (object id -> the object it
/// rests on or is in). Returns every object's position, ground at the bottom (`y` grows
/// downwards in the graph view, so higher levels have smaller `y`).
pub fn job_layer(
    labels: &BTreeMap<String, String>,
    rests_on: &BTreeMap<String, String>,
) -> BTreeMap<String, [f32; 2]> {
    let slot = widest(labels.values().map(String::as_str)) + GAP_X;
    // Children of each object, and the roots (objects resting on nothing known).
    let mut children: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    let mut roots: Vec<&str> = Vec::new();
    for id in labels.keys() {
        match rests_on.get(id).filter(|below| labels.contains_key(*below)) {
            Some(below) if below != id => children.entry(below.as_str()).or_default().push(id),
            _ => roots.push(id),
        }
    }
    // Roots that carry others first (the ground), then the free objects.
    roots.sort_by_key(|r| (!children.contains_key(r), *r));
    let mut pos = BTreeMap::new();
    let mut next_slot = 0.0_f32;
    let mut seen = BTreeSet::new();
    for root in roots {
        let level = if children.contains_key(root) { 0 } else { 1 };
        place_subtree(
            root,
            level,
            &children,
            slot,
            &mut next_slot,
            &mut pos,
            &mut seen,
        );
    }
    // Objects on a cycle of `on` (should not happen): side by side, one level up.
    for id in labels.keys() {
        if !pos.contains_key(id.as_str()) {
            pos.insert(id.as_str(), [next_slot * slot, -row_step()]);
            next_slot += 1.0;
        }
    }
    pos.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
}

fn place_subtree<'a>(
    id: &'a str,
    level: usize,
    children: &BTreeMap<&'a str, Vec<&'a str>>,
    slot: f32,
    next_slot: &mut f32,
    pos: &mut BTreeMap<&'a str, [f32; 2]>,
    seen: &mut BTreeSet<&'a str>,
) -> f32 {
    if !seen.insert(id) {
        return *next_slot * slot;
    }
    let y = -(level as f32) * row_step();
    let kids = children.get(id).map(Vec::as_slice).unwrap_or_default();
    let xs: Vec<f32> = kids
        .iter()
        .map(|k| place_subtree(k, level + 1, children, slot, next_slot, pos, seen))
        .collect();
    let x = if xs.is_empty() {
        let x = *next_slot * slot;
        *next_slot += 1.0;
        x
    } else {
        xs.iter().sum::<f32>() / xs.len() as f32
    };
    pos.insert(id, [x, y]);
    x
}

/// The cross layer: components (`left`) in a column, objects (`right`) in a column beside it.
pub fn two_columns(left: &[String], right: &[String]) -> (Vec<[f32; 2]>, Vec<[f32; 2]>) {
    let column = widest(left.iter().chain(right).map(String::as_str)) + GAP_X;
    let col = |x: f32, n: usize| -> Vec<[f32; 2]> {
        (0..n).map(|i| [x, i as f32 * row_step()]).collect()
    };
    (col(0.0, left.len()), col(column, right.len()))
}

/// The LED legend: `labels` side by side on one row, centred on 0, apart.
pub fn legend_positions(labels: &[&str]) -> Vec<[f32; 2]> {
    let slot = widest(labels.iter().copied()) + GAP_X;
    let n = labels.len() as f32;
    (0..labels.len())
        .map(|i| [(i as f32 - (n - 1.0) / 2.0) * slot, 0.0])
        .collect()
}

/// The legend's extent `[width, height]` with a margin (its view's visual bounds).
pub fn legend_bounds() -> [f32; 2] {
    let labels = &crate::logger::led::SHORT;
    let slot = widest(labels.iter().copied()) + GAP_X;
    [slot * labels.len() as f32, LABEL_HEIGHT * 2.5]
}

/// The Fig. 14 scene of one decision, in image units (one unit per matrix entry, `y` down):
/// where each of the three matrices starts, where the row labels go.
pub mod matrices {
    /// Columns of a capability matrix: `[s q P]` with `P = (x, y, z)`.
    pub const COLUMNS: [&str; 5] = ["s", "q", "Px", "Py", "Pz"];
    /// Space between two matrices, in entries.
    pub const GAP: f32 = 2.0;
    /// Where the strip of row names starts, left of the first matrix, in entries.
    pub const ROW_STRIP_X: f32 = -3.5;
    /// How wide the strip of row names is, in entries.
    pub const ROW_STRIP_WIDTH: f32 = 3.0;
    /// The y of the column headers.
    pub const HEADER_Y: f32 = -0.45;
    /// The y of each matrix's title.
    pub const TITLE_Y: f32 = -1.3;

    /// The x where matrix `i` (0 = C_job, 1 = C_self, 2 = C_req) starts.
    pub fn origin_x(i: usize) -> f32 {
        i as f32 * (COLUMNS.len() as f32 + GAP)
    }

    /// The centre of entry (`row`, `col`) of a matrix, relative to its start.
    pub fn cell_centre(row: usize, col: usize) -> [f32; 2] {
        [col as f32 + 0.5, row as f32 + 0.5]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(
        pos: &BTreeMap<String, [f32; 2]>,
        l: &BTreeMap<String, String>,
    ) -> Vec<(String, [f32; 2])> {
        pos.iter().map(|(id, p)| (l[id].clone(), *p)).collect()
    }

    #[test]
    fn robot_layer_columns_are_wider_than_any_label() {
        let robots = vec!["L1 (L, tower 0)".to_string(), "M1 (M, tower 1)".into()];
        let comps = vec![
            vec![
                "L1#0 perception L1".to_string(),
                "L1#1 locomotion L2".into(),
            ],
            vec!["M1#0 manipulation L1 x2".to_string()],
        ];
        let (r, c) = robot_layer(&robots, &comps);
        let mut all: Vec<(String, [f32; 2])> = robots.iter().cloned().zip(r).collect();
        for (ls, ps) in comps.iter().zip(&c) {
            all.extend(ls.iter().cloned().zip(ps.iter().copied()));
        }
        assert_eq!(all.len(), 5);
        assert_eq!(first_overlap(&all), None, "{all:?}");
        // Components under their robot.
        assert_eq!(c[1][0][0], all[1].1[0]);
        assert!(c[1][0][1] > 0.0);
    }

    #[test]
    fn job_layer_is_a_tree_from_the_ground_up() {
        let l: BTreeMap<String, String> = [
            "j.ground", "j.table", "j.place", "j.box1", "j.box2", "j.box3", "j.box4",
        ]
        .iter()
        .map(|id| (id.to_string(), id.trim_start_matches("j.").to_string()))
        .collect();
        let on: BTreeMap<String, String> = [
            ("j.table", "j.ground"),
            ("j.place", "j.ground"),
            ("j.box1", "j.table"),
            ("j.box2", "j.table"),
            ("j.box3", "j.place"),
            // box4 is in a gripper: on nothing.
        ]
        .iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect();
        let p = job_layer(&l, &on);
        assert_eq!(p.len(), 7);
        assert_eq!(first_overlap(&labels(&p, &l)), None, "{p:?}");
        // Levels: ground lowest (largest y), boxes above the table.
        assert!(p["j.table"][1] < p["j.ground"][1]);
        assert!(p["j.box1"][1] < p["j.table"][1]);
        assert_eq!(p["j.box3"][1], p["j.box1"][1]);
        // The table is centred over its boxes.
        assert_eq!(p["j.table"][0], (p["j.box1"][0] + p["j.box2"][0]) / 2.0);
        // The free box stands beside the tree, one level up.
        assert_eq!(p["j.box4"][1], p["j.table"][1]);
        assert!(p.values().filter(|q| q[0] >= p["j.box4"][0]).count() == 1);
        // A cycle does not hang, and everything is placed.
        let cyc: BTreeMap<String, String> = [("a", "b"), ("b", "a")]
            .iter()
            .map(|(x, y)| (x.to_string(), y.to_string()))
            .collect();
        let l2: BTreeMap<String, String> = ["a", "b"]
            .iter()
            .map(|x| (x.to_string(), x.to_string()))
            .collect();
        let p2 = job_layer(&l2, &cyc);
        assert_eq!(p2.len(), 2);
        assert_eq!(first_overlap(&labels(&p2, &l2)), None);
    }

    #[test]
    fn overlap_is_symmetric_and_needs_both_axes() {
        let a = ("abcdef", [0.0, 0.0]);
        assert!(labels_overlap(a, ("abcdef", [10.0, 5.0])));
        assert!(labels_overlap(("abcdef", [10.0, 5.0]), a));
        assert!(!labels_overlap(a, ("abcdef", [0.0, LABEL_HEIGHT + 1.0])));
        assert!(!labels_overlap(
            a,
            ("abcdef", [label_size("abcdef")[0] + 1.0, 0.0])
        ));
    }
}
