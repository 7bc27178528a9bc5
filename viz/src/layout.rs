//! Where the [`crate::Logger`] draws what has no place of its own: the nodes of a team's
//! graph layers and the cells of the Fig. 14 matrices.
//!
//! Graph nodes get explicit positions (the blueprint turns the graph view's forces off), laid
//! out so that no two labels overlap at any zoom: rerun's graph view draws a labelled node as
//! its label, and scales labels with the scene, so labels that are apart in scene units stay
//! apart on screen. A label's size is estimated generously ([`label_size`]); columns are as
//! wide as the widest label of the layer plus a gap, rows as tall as a label plus a gap.
//!
//! - The robot layer: one block per robot (tower members bottom first, then by id), the
//!   robot on top, its components below it, in their order; two blocks to a row, centred.
//! - The job layer: a tree by `on` / `in` (what rests on or in what): the ground at the
//!   bottom, tables and places above it, boxes above what they rest on; an object on
//!   nothing (a box in a gripper) stands beside the tree, one level up; centred on `x = 0`.
//! - The cross layer (components and the objects they touch or see): components in a column
//!   on the left, objects on the right.
//!
//! The team views do not fit themselves to their data: rerun's graph view keeps the visual
//! bounds of what it first drew, so a later, larger team would be cut off. The blueprint
//! gives them fixed bounds instead ([`robot_layer_bounds`], [`job_layer_bounds`]): room for
//! the paper's largest team (three robots of three components) and job (four objects side
//! by side, three levels), so every team of the scenario shows whole. A larger one is cut
//! at the edges (scroll over the view to zoom out).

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

/// Robots side by side in the robot layer; more go on further rows (a team of three is two
/// robots over one, which fits a half-width view better than three in a row).
pub const ROBOTS_PER_ROW: usize = 2;

/// The robot layer: `robots` in column order, each with the labels of its components in
/// order; `robot_labels` and `component_labels` the labels drawn. Returns the position of
/// every robot and of every component (`[robot][component]`): [`ROBOTS_PER_ROW`] robots to a
/// row of blocks, each robot over its components, the whole centred on `(0, 0)`.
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
    let n = robot_labels.len().max(component_labels.len());
    let per_row = n.clamp(1, ROBOTS_PER_ROW);
    let block_rows = 1 + component_labels.iter().map(Vec::len).max().unwrap_or(0);
    let blocks = n.div_ceil(per_row).max(1);
    // A block is a robot and its components, then half a row of space.
    let block = (block_rows as f32 + 0.5) * row_step();
    let height = (blocks - 1) as f32 * block + (block_rows - 1) as f32 * row_step();
    let at = |i: usize, k: usize| {
        let (col, blk) = (i % per_row, i / per_row);
        [
            (col as f32 - (per_row as f32 - 1.0) / 2.0) * column,
            blk as f32 * block + k as f32 * row_step() - height / 2.0,
        ]
    };
    let robots = (0..robot_labels.len()).map(|i| at(i, 0)).collect();
    let components = component_labels
        .iter()
        .enumerate()
        .map(|(i, comps)| (0..comps.len()).map(|k| at(i, k + 1)).collect())
        .collect();
    (robots, components)
}

/// The widest label the team views are sized for, in characters (a component's, as
/// `locomotion lv2 t1 (unusable)`).
pub const TEAM_LABEL_CHARS: usize = 28;
/// Robots side by side the robot layer's view has room for.
pub const TEAM_ROBOTS_SHOWN: usize = 3;
/// Components under a robot the robot layer's view has room for.
pub const TEAM_COMPONENTS_SHOWN: usize = 3;
/// Objects side by side the job layer's view has room for.
pub const JOB_SLOTS_SHOWN: usize = 4;
/// Levels of objects (ground, tables, boxes) the job layer's view has room for.
pub const JOB_LEVELS_SHOWN: usize = 3;
/// The widest object label the job layer's view is sized for, in characters (`box1 (hot)`).
pub const JOB_LABEL_CHARS: usize = 10;
/// Free space around the team views' content, in scene units.
pub const TEAM_MARGIN: f32 = 12.0;

fn chars_width(chars: usize) -> f32 {
    label_size(&"m".repeat(chars))[0]
}

/// The robot layer view's visual bounds, `([min_x, min_y], [max_x, max_y])`:
/// [`TEAM_ROBOTS_SHOWN`] robots with labels of [`TEAM_LABEL_CHARS`] characters, each over
/// [`TEAM_COMPONENTS_SHOWN`] components, as [`robot_layer`] places them.
pub fn robot_layer_bounds() -> ([f32; 2], [f32; 2]) {
    let label = chars_width(TEAM_LABEL_CHARS);
    let column = label + GAP_X;
    let per_row = TEAM_ROBOTS_SHOWN.clamp(1, ROBOTS_PER_ROW);
    let blocks = TEAM_ROBOTS_SHOWN.div_ceil(per_row);
    let block_rows = 1 + TEAM_COMPONENTS_SHOWN;
    let height = (blocks - 1) as f32 * (block_rows as f32 + 0.5) * row_step()
        + (block_rows - 1) as f32 * row_step();
    let half_w = (per_row as f32 - 1.0) / 2.0 * column + label / 2.0 + TEAM_MARGIN;
    let half_h = height / 2.0 + LABEL_HEIGHT / 2.0 + TEAM_MARGIN;
    ([-half_w, -half_h], [half_w, half_h])
}

/// The job layer view's visual bounds, `([min_x, min_y], [max_x, max_y])`:
/// [`JOB_SLOTS_SHOWN`] labels of [`JOB_LABEL_CHARS`] characters side by side as
/// [`job_layer`] places them, on [`JOB_LEVELS_SHOWN`] levels from the ground up.
pub fn job_layer_bounds() -> ([f32; 2], [f32; 2]) {
    let label = chars_width(JOB_LABEL_CHARS);
    let slot = label + GAP_X;
    let half_w = (JOB_SLOTS_SHOWN as f32 - 1.0) / 2.0 * slot + label / 2.0 + TEAM_MARGIN;
    let top = -((JOB_LEVELS_SHOWN as f32 - 1.0) * row_step()) - LABEL_HEIGHT / 2.0 - TEAM_MARGIN;
    let bottom = LABEL_HEIGHT / 2.0 + TEAM_MARGIN;
    ([-half_w, top], [half_w, bottom])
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
    // Centred on x = 0.
    let (lo, hi) = pos.values().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
        (lo.min(p[0]), hi.max(p[0]))
    });
    let shift = if pos.is_empty() { 0.0 } else { (lo + hi) / 2.0 };
    pos.into_iter()
        .map(|(k, v)| (k.to_string(), [v[0] - shift, v[1]]))
        .collect()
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

/// Labels to a row of the LED legend (six classes: two rows, which fit the legend's short,
/// wide view at full size).
pub const LEGEND_PER_ROW: usize = 3;

/// The LED legend: `labels` in rows of [`LEGEND_PER_ROW`], centred on 0, apart.
pub fn legend_positions(labels: &[&str]) -> Vec<[f32; 2]> {
    let slot = widest(labels.iter().copied()) + GAP_X;
    let per_row = labels.len().clamp(1, LEGEND_PER_ROW);
    let rows = labels.len().div_ceil(per_row);
    (0..labels.len())
        .map(|i| {
            let (col, row) = (i % per_row, i / per_row);
            [
                (col as f32 - (per_row as f32 - 1.0) / 2.0) * slot,
                (row as f32 - (rows as f32 - 1.0) / 2.0) * row_step(),
            ]
        })
        .collect()
}

/// The legend's extent `[width, height]` with a margin (its view's visual bounds).
pub fn legend_bounds() -> [f32; 2] {
    let labels = &crate::led::SHORT;
    let slot = widest(labels.iter().copied()) + GAP_X;
    let per_row = labels.len().clamp(1, LEGEND_PER_ROW);
    let rows = labels.len().div_ceil(per_row);
    [
        slot * per_row as f32,
        (rows as f32 - 1.0) * row_step() + LABEL_HEIGHT * 2.0,
    ]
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
    /// Rows the view has room for: every domain at the default levels (1, 2, 3).
    pub const ROWS_SHOWN: usize = 9;

    /// The view's visual bounds, `([min_x, min_y], [max_x, max_y])`: the row names, the
    /// three matrices of [`ROWS_SHOWN`] rows, their headers and titles. Fixed, because
    /// rerun's 2D view keeps the bounds of what it showed first (a view that first drew
    /// without the row names would leave them out).
    pub fn bounds() -> ([f32; 2], [f32; 2]) {
        (
            [ROW_STRIP_X - 0.3, TITLE_Y - 0.6],
            [
                origin_x(2) + COLUMNS.len() as f32 + 0.3,
                ROWS_SHOWN as f32 + 0.3,
            ],
        )
    }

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
        // Components under their robot (y grows downwards).
        assert_eq!(c[1][0][0], all[1].1[0]);
        assert!(c[1][0][1] > all[1].1[1]);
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

    fn all_labels(l: &str, r: &[[f32; 2]], c: &[Vec<[f32; 2]>]) -> Vec<(String, [f32; 2])> {
        r.iter()
            .chain(c.iter().flatten())
            .map(|p| (l.to_string(), *p))
            .collect()
    }

    fn inside(b: ([f32; 2], [f32; 2]), label: &str, p: [f32; 2]) -> bool {
        let (lo, hi) = label_box(label, p);
        lo[0] >= b.0[0] && lo[1] >= b.0[1] && hi[0] <= b.1[0] && hi[1] <= b.1[1]
    }

    #[test]
    fn the_largest_team_and_job_fit_their_views() {
        // Three robots of three components, with the widest labels sized for.
        let wide = "m".repeat(TEAM_LABEL_CHARS);
        let robots = vec![wide.clone(); TEAM_ROBOTS_SHOWN];
        let comps = vec![vec![wide.clone(); TEAM_COMPONENTS_SHOWN]; TEAM_ROBOTS_SHOWN];
        let (r, c) = robot_layer(&robots, &comps);
        let b = robot_layer_bounds();
        assert!(r
            .iter()
            .chain(c.iter().flatten())
            .all(|p| inside(b, &wide, *p)));
        // Two robots over one, with their components.
        assert_eq!(r[0][1], r[1][1]);
        assert_eq!(r[2][0], r[0][0]);
        assert!(r[2][1] > c[0][TEAM_COMPONENTS_SHOWN - 1][1]);
        assert_eq!(first_overlap(&all_labels(&wide, &r, &c)), None);
        // A fifth robot does not fit: the bounds are not needlessly large.
        let five = vec![wide.clone(); 5];
        let (r5, c5) = robot_layer(&five, &vec![vec![wide.clone(); 3]; 5]);
        assert!(!r5
            .iter()
            .chain(c5.iter().flatten())
            .all(|p| inside(b, &wide, *p)));
        // A smaller team is centred.
        let (r2, c2) = robot_layer(&robots[..2], &comps[..2]);
        assert_eq!(r2[0][0], -r2[1][0]);
        assert_eq!(r2[0][1], -c2[0][TEAM_COMPONENTS_SHOWN - 1][1]);

        // Four boxes on a table and a place, on the ground.
        let w = "m".repeat(JOB_LABEL_CHARS);
        let ids = ["g", "t", "p", "b1", "b2", "b3", "b4"];
        let l: BTreeMap<String, String> = ids.iter().map(|i| (i.to_string(), w.clone())).collect();
        let on: BTreeMap<String, String> = [
            ("t", "g"),
            ("p", "g"),
            ("b1", "t"),
            ("b2", "t"),
            ("b3", "p"),
            ("b4", "p"),
        ]
        .iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect();
        let p = job_layer(&l, &on);
        let b = job_layer_bounds();
        assert!(p.values().all(|q| inside(b, &w, *q)), "{p:?} in {b:?}");
        let xs = p.values().map(|q| q[0]);
        let (lo, hi) = xs.fold((f32::MAX, f32::MIN), |(a, b), x| (a.min(x), b.max(x)));
        assert_eq!(lo, -hi, "centred");
    }

    #[test]
    fn the_matrices_view_holds_names_and_all_three_matrices() {
        use matrices::*;
        let (lo, hi) = bounds();
        assert!(lo[0] <= ROW_STRIP_X && lo[1] < TITLE_Y);
        assert!(hi[0] >= origin_x(2) + COLUMNS.len() as f32);
        assert!(hi[1] >= ROWS_SHOWN as f32);
    }

    #[test]
    fn the_legend_fits_its_view_apart() {
        let labels = crate::led::SHORT;
        let p = legend_positions(&labels);
        let all: Vec<(String, [f32; 2])> = labels
            .iter()
            .map(|l| l.to_string())
            .zip(p.clone())
            .collect();
        assert_eq!(first_overlap(&all), None, "{all:?}");
        let [w, h] = legend_bounds();
        let b = ([-w / 2.0, -h / 2.0], [w / 2.0, h / 2.0]);
        assert!(
            labels.iter().zip(&p).all(|(l, q)| inside(b, l, *q)),
            "{p:?} in {b:?}"
        );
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
