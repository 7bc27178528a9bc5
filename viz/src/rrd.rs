//! Reading a saved recording back: what a viewer of an `.rrd` file (from
//! [`crate::RerunTarget::Save`]) would see, for tests and tools that check a run without a
//! viewer.
//!
//! [`read`] decodes the file with rerun's own decoder (`re_log_encoding`, the same version
//! as the SDK that wrote it) into a [`Recording`]: every data chunk of every recording in
//! the file (blueprints and store infos left out). Its methods answer questions by entity
//! path (the paths of [`crate::paths`], with or without the leading `/`) and
//! component ([`component`] names the ones the [`crate::Logger`] writes):
//!
//! - [`Recording::entity_paths`]: every entity with data;
//! - [`Recording::rows_with`], [`Recording::latest_len`], [`Recording::times`]: rows of an
//!   entity that carry a component, how many instances the latest such row has, and on
//!   which times of a timeline;
//! - the fleet (`world/robots`, one `Boxes3D` batch per pose update, labelled by robot id):
//!   [`Recording::robot_rows`], [`Recording::robot_track`], [`Recording::latest_centres`];
//! - a team's graph layers (`teams/<agent>/robot_layer`, ...): [`Recording::graph_counts`],
//!   [`Recording::graph_nodes`];
//! - text logs (`decisions`, `events`, `bridge`): [`Recording::text_lines`];
//! - graph layouts: [`Recording::graph_layout`] (node ids, labels, positions);
//! - the layout sent with it: [`Recording::blueprint_views`], [`Recording::blueprint_names`].
//!
//! [`first_store`] and [`replay`] send a saved recording on again, as it was (its own
//! recording id and blueprint): `capmesh viz --open FILE --rerun web` serves a saved run to
//! a browser that way.
//!
//! "Latest" is by row id (rerun's time-ordered ids of logged rows, so the last one logged).
//! Nothing here panics on a bad file: a file that cannot be opened, is not an `.rrd`, is
//! cut short or holds a chunk that does not decode is an [`RrdError`] naming the file, and
//! data of an unexpected type reads as absent.

use rerun::external::arrow::array::{
    Array, ArrayRef, FixedSizeListArray, Float32Array, LargeStringArray, ListArray, StringArray,
};
use rerun::external::re_log_encoding::rrd::DecoderApp;
use rerun::log::{Chunk, LogMsg, RowId};
use rerun::EntityPath;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

pub use rerun::ComponentIdentifier;

/// The components the [`crate::Logger`] writes, by what they are.
pub mod component {
    use super::ComponentIdentifier;

    /// The centres of a `Boxes3D` batch (`world/robots`, `world/objects`).
    pub fn box_centers() -> ComponentIdentifier {
        rerun::Boxes3D::descriptor_centers().component
    }

    /// The labels of a `Boxes3D` batch (robot ids on `world/robots`).
    pub fn box_labels() -> ComponentIdentifier {
        rerun::Boxes3D::descriptor_labels().component
    }

    /// The node ids of a graph layer.
    pub fn graph_nodes() -> ComponentIdentifier {
        rerun::GraphNodes::descriptor_node_ids().component
    }

    /// The labels of a graph layer's nodes.
    pub fn graph_labels() -> ComponentIdentifier {
        rerun::GraphNodes::descriptor_labels().component
    }

    /// The positions of a graph layer's nodes.
    pub fn graph_positions() -> ComponentIdentifier {
        rerun::GraphNodes::descriptor_positions().component
    }

    /// The edges of a graph layer.
    pub fn graph_edges() -> ComponentIdentifier {
        rerun::GraphEdges::descriptor_edges().component
    }

    /// The text of a `TextLog` line.
    pub fn text() -> ComponentIdentifier {
        rerun::TextLog::descriptor_text().component
    }

    /// The values of a `Scalars` point (`metrics/...`).
    pub fn scalars() -> ComponentIdentifier {
        rerun::Scalars::descriptor_scalars().component
    }

    /// The labels of a `Points2D` batch (a matrix's values, columns and rows).
    pub fn point_labels() -> ComponentIdentifier {
        rerun::Points2D::descriptor_labels().component
    }

    /// The class ids of a `Boxes3D` batch (the LED classes of `world/robots`).
    pub fn box_class_ids() -> ComponentIdentifier {
        rerun::Boxes3D::descriptor_class_ids().component
    }

    /// The marker of a `Clear` (what a cleared view logs).
    pub fn clear() -> ComponentIdentifier {
        rerun::Clear::descriptor_is_recursive().component
    }

    /// The pixels of an `Image` (the `matrices/<agent>/<matrix>` matrices).
    pub fn image_buffer() -> ComponentIdentifier {
        rerun::Image::descriptor_buffer().component
    }
}

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
#[error("{}: {reason}", path.display())]
pub struct RrdError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong with it (cannot open, not an `.rrd`, cut short, a bad chunk).
    pub reason: String,
}

/// A saved recording, decoded: its data chunks and its blueprint's.
#[derive(Debug, Clone)]
pub struct Recording {
    path: PathBuf,
    chunks: Vec<Chunk>,
    blueprint: Vec<Chunk>,
}

/// One view of a recording's blueprint, as the viewer reads it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BlueprintView {
    /// Its name.
    pub name: String,
    /// Rerun's view class (`3D`, `2D`, `Graph`, `TextLog`, `TimeSeries`, ...).
    pub class: String,
    /// Its space origin.
    pub origin: String,
    /// Its contents: query expressions (`$origin/**`, `/decisions`, ...).
    pub contents: Vec<String>,
    /// The view properties the blueprint sets, by archetype (`TimeAxis`, `VisualBounds2D`,
    /// ...), sorted.
    pub properties: Vec<String>,
}

/// Reads the `.rrd` file at `path`. Fails, naming the file, when it cannot be opened, holds
/// no rerun stream at all (an empty file, another format), ends in the middle of a message
/// (a recording that was not finished: see [`crate::Logger::finish`]) or holds a chunk that
/// does not decode.
pub fn read(path: &Path) -> Result<Recording, RrdError> {
    let fail = |reason: String| RrdError {
        path: path.to_path_buf(),
        reason,
    };
    let file = std::fs::File::open(path).map_err(|e| fail(format!("cannot open: {e}")))?;
    let len = file
        .metadata()
        .map_err(|e| fail(format!("cannot read its size: {e}")))?
        .len();
    let mut messages = DecoderApp::decode_lazy(std::io::BufReader::new(file));
    let mut chunks = Vec::new();
    let mut blueprint = Vec::new();
    let mut decoded = 0usize;
    for msg in messages.by_ref() {
        let msg = msg.map_err(|e| fail(format!("not a rerun recording, or damaged: {e}")))?;
        decoded += 1;
        if let LogMsg::ArrowMsg(store, arrow) = msg {
            let chunk = Chunk::from_arrow_msg(&arrow)
                .map_err(|e| fail(format!("a chunk does not decode: {e}")))?;
            if store.is_recording() {
                chunks.push(chunk);
            } else if store.is_blueprint() {
                blueprint.push(chunk);
            }
        }
    }
    if decoded == 0 {
        return Err(fail(format!(
            "no rerun messages in {len} byte(s): not an .rrd recording"
        )));
    }
    let used = messages.num_bytes_processed();
    if used < len {
        return Err(fail(format!(
            "cut short: {} byte(s) after the last complete message (of {len}); was the \
             recording finished?",
            len - used
        )));
    }
    Ok(Recording {
        path: path.to_path_buf(),
        chunks,
        blueprint,
    })
}

fn open_messages(path: &Path) -> Result<impl Iterator<Item = Result<LogMsg, RrdError>>, RrdError> {
    let fail = |reason: String| RrdError {
        path: path.to_path_buf(),
        reason,
    };
    let file = std::fs::File::open(path).map_err(|e| fail(format!("cannot open: {e}")))?;
    let p = path.to_path_buf();
    Ok(
        DecoderApp::decode_lazy(std::io::BufReader::new(file)).map(move |m| {
            m.map_err(|e| RrdError {
                path: p.clone(),
                reason: format!("not a rerun recording, or damaged: {e}"),
            })
        }),
    )
}

/// The application id and recording id of the first recording in the file at `path`.
pub fn first_store(path: &Path) -> Result<(String, String), RrdError> {
    for msg in open_messages(path)? {
        if let LogMsg::SetStoreInfo(info) = msg? {
            let id = &info.info.store_id;
            if id.is_recording() {
                return Ok((
                    id.application_id().to_string(),
                    id.recording_id().to_string(),
                ));
            }
        }
    }
    Err(RrdError {
        path: path.to_path_buf(),
        reason: "no recording in it".into(),
    })
}

/// The most rows a chunk merged by [`replay`] holds (rerun's own store compacts to the same).
pub const MERGED_MAX_ROWS: usize = 4096;
/// The most bytes a chunk merged by [`replay`] holds (rerun's own store: 384 KiB).
pub const MERGED_MAX_BYTES: u64 = 12 * 8 * 4096;

/// What [`replay`] sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Replayed {
    /// Messages read from the file.
    pub read: usize,
    /// Messages sent: the file's, with the data chunks of one entity merged.
    pub sent: usize,
}

/// Sends the file at `path` to `stream`'s sink (recordings and blueprints with their own ids;
/// open `stream` with the ids of [`first_store`] so the viewer shows one recording): every
/// message as it is, except that successive data chunks of one entity are merged (up to
/// [`MERGED_MAX_ROWS`] rows and [`MERGED_MAX_BYTES`]), as rerun's store compacts them. A
/// recording logged live is many small chunks, and the web viewer takes in only a few
/// messages per frame it draws (a few a second under a software renderer), so a saved run
/// arrives in far fewer messages, and whole sooner, merged. `merge: false` sends every
/// message as it is.
pub fn replay(
    path: &Path,
    stream: &rerun::RecordingStream,
    merge: bool,
) -> Result<Replayed, RrdError> {
    use rerun::SizeBytes as _;
    use std::collections::HashMap;
    let fail = |reason: String| RrdError {
        path: path.to_path_buf(),
        reason,
    };
    let mut out = Replayed { read: 0, sent: 0 };
    // Per store and entity: the chunk being merged, in the order entities first appeared.
    let mut pending: HashMap<(rerun::StoreId, EntityPath), Chunk> = HashMap::new();
    let mut order: Vec<(rerun::StoreId, EntityPath)> = Vec::new();
    let send = |store: rerun::StoreId, chunk: &Chunk, out: &mut Replayed| {
        let arrow = chunk
            .to_arrow_msg()
            .map_err(|e| fail(format!("a chunk does not encode again: {e}")))?;
        stream.record_msg(LogMsg::ArrowMsg(store, arrow));
        out.sent += 1;
        Ok::<(), RrdError>(())
    };
    for msg in open_messages(path)? {
        let msg = msg?;
        out.read += 1;
        let LogMsg::ArrowMsg(store, arrow) = &msg else {
            stream.record_msg(msg);
            out.sent += 1;
            continue;
        };
        if !store.is_recording() || !merge {
            stream.record_msg(msg);
            out.sent += 1;
            continue;
        }
        let chunk = Chunk::from_arrow_msg(arrow)
            .map_err(|e| fail(format!("a chunk does not decode: {e}")))?;
        let key = (store.clone(), chunk.entity_path().clone());
        let next = match pending.remove(&key) {
            None => {
                order.push(key.clone());
                chunk
            }
            Some(prev)
                if prev.concatenable(&chunk)
                    && prev.num_rows() + chunk.num_rows() <= MERGED_MAX_ROWS
                    && prev.heap_size_bytes() + chunk.heap_size_bytes() <= MERGED_MAX_BYTES =>
            {
                Chunk::concat_and_sort(&prev, &chunk)
                    .map_err(|e| fail(format!("chunks do not merge: {e}")))?
            }
            Some(prev) => {
                send(key.0.clone(), &prev, &mut out)?;
                chunk
            }
        };
        pending.insert(key, next);
    }
    for key in order {
        if let Some(chunk) = pending.remove(&key) {
            send(key.0, &chunk, &mut out)?;
        }
    }
    if out.read == 0 {
        return Err(RrdError {
            path: path.to_path_buf(),
            reason: "no rerun messages in it: not an .rrd recording".into(),
        });
    }
    Ok(out)
}

impl Recording {
    /// The file it was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every data chunk, in the order of the file.
    pub fn chunks(&self) -> &[Chunk] {
        &self.chunks
    }

    /// The chunks of one entity (`"world/robots"` and `"/world/robots"` are the same).
    pub fn chunks_of(&self, entity: impl Into<EntityPath>) -> impl Iterator<Item = &Chunk> + '_ {
        let entity = entity.into();
        self.chunks
            .iter()
            .filter(move |c| *c.entity_path() == entity)
    }

    /// Every entity path with data, as rerun writes them (`/world/robots`, `/teams/L1/job_layer`,
    /// the root `/`).
    pub fn entity_paths(&self) -> BTreeSet<String> {
        self.chunks
            .iter()
            .map(|c| c.entity_path().to_string())
            .collect()
    }

    /// Every row of `entity` that carries `component`: its row id and the component's
    /// instances in it, in row order (oldest first).
    fn rows(
        &self,
        entity: impl Into<EntityPath>,
        component: ComponentIdentifier,
    ) -> Vec<(RowId, ArrayRef)> {
        let mut out: Vec<(RowId, ArrayRef)> = self
            .chunks_of(entity)
            .filter_map(|c| Some((c, c.components().get_array(component)?)))
            .flat_map(|(c, list)| valid_rows(c, list))
            .collect();
        out.sort_by_key(|(row, _)| *row);
        out
    }

    /// How many rows of `entity` carry `component` (how many times it was logged there).
    pub fn rows_with(
        &self,
        entity: impl Into<EntityPath>,
        component: ComponentIdentifier,
    ) -> usize {
        self.rows(entity, component).len()
    }

    /// How many instances of `component` the latest row of `entity` that carries it has
    /// (boxes in the latest batch, nodes in the latest graph); `None` if no row does.
    pub fn latest_len(
        &self,
        entity: impl Into<EntityPath>,
        component: ComponentIdentifier,
    ) -> Option<usize> {
        self.rows(entity, component).last().map(|(_, a)| a.len())
    }

    /// The times on `timeline` (as rerun stores them: nanoseconds for a duration timeline
    /// such as [`crate::paths::SIM_TIME`]) of the rows of `entity` that carry `component`,
    /// in row order. Static rows and rows not on the timeline (or a timeline name rerun does
    /// not take, an empty one) are left out.
    pub fn times(
        &self,
        entity: impl Into<EntityPath>,
        component: ComponentIdentifier,
        timeline: &str,
    ) -> Vec<i64> {
        let Ok(timeline) = rerun::TimelineName::try_new(timeline) else {
            return Vec::new();
        };
        let mut out: Vec<(RowId, i64)> = self
            .chunks_of(entity)
            .filter(|c| !c.is_static())
            .flat_map(|c| {
                c.iter_component_indices(timeline, component)
                    .map(|(t, row)| (row, t.as_i64()))
                    .collect::<Vec<_>>()
            })
            .collect();
        out.sort_by_key(|(row, _)| *row);
        out.into_iter().map(|(_, t)| t).collect()
    }

    /// The box centres (`[x, y, z]`, y up) of the latest batch of a `Boxes3D` entity
    /// (`world/robots`: one per robot, in the order of its labels, the robots' ids).
    pub fn latest_centres(&self, entity: impl Into<EntityPath>) -> Option<Vec<[f32; 3]>> {
        let (_, centres) = self.rows(entity, component::box_centers()).pop()?;
        Some(
            (0..centres.len())
                .filter_map(|i| vec3(&centres, i))
                .collect(),
        )
    }

    /// How many rows of `world/robots` (pose updates of the fleet's batch) contain the robot
    /// `robot_id`, by the batch's labels (`<id> · <state>`, see
    /// [`crate::style::robot_label`]).
    pub fn robot_rows(&self, robot_id: &str) -> usize {
        self.rows(crate::paths::ROBOTS, component::box_labels())
            .iter()
            .filter(|(_, labels)| {
                strings(labels)
                    .iter()
                    .any(|l| crate::style::robot_of_label(l) == robot_id)
            })
            .count()
    }

    /// The labels of the latest `world/robots` batch, in order (`<id> · <state>`).
    pub fn latest_robot_labels(&self) -> Vec<String> {
        self.rows(crate::paths::ROBOTS, component::box_labels())
            .pop()
            .map(|(_, l)| strings(&l))
            .unwrap_or_default()
    }

    /// Where the robot `robot_id` was drawn in each `world/robots` row that contains it, in
    /// row order: the centre of its box (`[x, y, z]`, y up; a robot in a tower is drawn at
    /// its tower's floor point, lifted by the robots below it).
    pub fn robot_track(&self, robot_id: &str) -> Vec<[f32; 3]> {
        let entity = EntityPath::from(crate::paths::ROBOTS);
        let (labels, centres) = (component::box_labels(), component::box_centers());
        let mut out: Vec<(RowId, [f32; 3])> = Vec::new();
        for c in self.chunks_of(entity) {
            let (Some(l), Some(p)) = (
                c.components().get_array(labels),
                c.components().get_array(centres),
            ) else {
                continue;
            };
            for (i, row) in c.row_ids().enumerate() {
                if i >= l.len() || i >= p.len() || !l.is_valid(i) || !p.is_valid(i) {
                    continue;
                }
                let at = strings(&l.value(i))
                    .iter()
                    .position(|s| crate::style::robot_of_label(s) == robot_id);
                if let Some(centre) = at.and_then(|j| vec3(&p.value(i), j)) {
                    out.push((row, centre));
                }
            }
        }
        out.sort_by_key(|(row, _)| *row);
        out.into_iter().map(|(_, c)| c).collect()
    }

    /// Nodes and edges of the latest graph logged on `entity` (a team's layer:
    /// `teams/<agent>/robot_layer`, `job_layer`, `cross_layer`); `None` if none was.
    pub fn graph_counts(&self, entity: impl Into<EntityPath>) -> Option<(usize, usize)> {
        let entity = entity.into();
        let nodes = self.latest_len(entity.clone(), component::graph_nodes())?;
        let edges = self
            .latest_len(entity, component::graph_edges())
            .unwrap_or(0);
        Some((nodes, edges))
    }

    /// The node ids of the latest graph logged on `entity`, sorted (robots by id, components
    /// as `<robot>#<index>`, objects by id); `None` if none was.
    pub fn graph_nodes(&self, entity: impl Into<EntityPath>) -> Option<Vec<String>> {
        let (_, ids) = self.rows(entity, component::graph_nodes()).pop()?;
        let mut ids = strings(&ids);
        ids.sort();
        Some(ids)
    }

    /// The latest graph logged on `entity`, node by node: id, label and position (nodes
    /// without a label or a position get an empty one or `[NaN, NaN]`); `None` if none was.
    pub fn graph_layout(
        &self,
        entity: impl Into<EntityPath>,
    ) -> Option<Vec<(String, String, [f32; 2])>> {
        let entity = entity.into();
        let (_, ids) = self.rows(entity.clone(), component::graph_nodes()).pop()?;
        let ids = strings(&ids);
        let labels = self
            .rows(entity.clone(), component::graph_labels())
            .pop()
            .map(|(_, l)| strings(&l))
            .unwrap_or_default();
        let positions = self.rows(entity, component::graph_positions()).pop();
        Some(
            ids.into_iter()
                .enumerate()
                .map(|(i, id)| {
                    let pos = positions
                        .as_ref()
                        .and_then(|(_, p)| vec2(p, i))
                        .unwrap_or([f32::NAN; 2]);
                    (id, labels.get(i).cloned().unwrap_or_default(), pos)
                })
                .collect(),
        )
    }

    /// Whether the latest row logged on `entity` (any component) is a `Clear` (what the
    /// viewer shows there at the end is nothing); `false` when nothing was logged there.
    pub fn latest_is_clear(&self, entity: impl Into<EntityPath>) -> bool {
        let entity = entity.into();
        let clear = rerun::Clear::descriptor_is_recursive().component;
        let mut latest: Option<(RowId, bool)> = None;
        for c in self.chunks_of(entity) {
            let cleared = c.components().get_array(clear);
            for (i, row) in c.row_ids().enumerate() {
                let is_clear = cleared.is_some_and(|a| i < a.len() && a.is_valid(i));
                if latest.is_none_or(|(r, _)| row > r) {
                    latest = Some((row, is_clear));
                }
            }
        }
        latest.is_some_and(|(_, c)| c)
    }

    /// Whether the file carries a blueprint (a layout for the viewer).
    pub fn has_blueprint(&self) -> bool {
        !self.blueprint.is_empty()
    }

    /// The views of the file's blueprint, sorted by name.
    pub fn blueprint_views(&self) -> Vec<BlueprintView> {
        use rerun::external::re_sdk_types::blueprint::archetypes::{ViewBlueprint, ViewContents};
        let latest = |entity: &EntityPath, c: ComponentIdentifier| -> Vec<String> {
            let mut rows: Vec<(RowId, ArrayRef)> = self
                .blueprint
                .iter()
                .filter(|ch| ch.entity_path() == entity)
                .filter_map(|ch| Some((ch, ch.components().get_array(c)?)))
                .flat_map(|(ch, list)| valid_rows(ch, list))
                .collect();
            rows.sort_by_key(|(r, _)| *r);
            rows.pop().map(|(_, a)| strings(&a)).unwrap_or_default()
        };
        let class = ViewBlueprint::descriptor_class_identifier().component;
        let views: BTreeSet<EntityPath> = self
            .blueprint
            .iter()
            .filter(|c| c.components().get_array(class).is_some())
            .map(|c| c.entity_path().clone())
            .collect();
        let mut out: Vec<BlueprintView> = views
            .iter()
            .map(|v| {
                let contents_path = v.join(&EntityPath::from_single_string("ViewContents"));
                BlueprintView {
                    name: latest(v, ViewBlueprint::descriptor_display_name().component)
                        .pop()
                        .unwrap_or_default(),
                    class: latest(v, class).pop().unwrap_or_default(),
                    origin: latest(v, ViewBlueprint::descriptor_space_origin().component)
                        .pop()
                        .unwrap_or_default(),
                    contents: latest(&contents_path, ViewContents::descriptor_query().component),
                    properties: self
                        .blueprint
                        .iter()
                        .map(|c| c.entity_path())
                        .filter(|p| p.parent().as_ref() == Some(v) && *p != &contents_path)
                        .filter_map(|p| p.last().map(|part| part.unescaped_str().to_string()))
                        .collect::<BTreeSet<_>>()
                        .into_iter()
                        .collect(),
                }
            })
            .collect();
        out.sort_by(|a, b| a.name.cmp(&b.name));
        out
    }

    /// The names of the blueprint's containers (the tabs among them), sorted.
    pub fn blueprint_names(&self) -> Vec<String> {
        use rerun::external::re_sdk_types::blueprint::archetypes::ContainerBlueprint;
        let name = ContainerBlueprint::descriptor_display_name().component;
        let mut out: Vec<String> = self
            .blueprint
            .iter()
            .filter_map(|c| Some((c, c.components().get_array(name)?)))
            .flat_map(|(c, list)| valid_rows(c, list))
            .flat_map(|(_, a)| strings(&a))
            .collect();
        out.sort();
        out.dedup();
        out
    }

    /// The strings (labels, ids, text) of the latest row of `entity` that carries
    /// `component`, in order; empty if none does.
    pub fn latest_strings(
        &self,
        entity: impl Into<EntityPath>,
        component: ComponentIdentifier,
    ) -> Vec<String> {
        self.rows(entity, component)
            .pop()
            .map(|(_, a)| strings(&a))
            .unwrap_or_default()
    }

    /// Every line of a `TextLog` entity (`decisions`, `events`, `bridge`), in row order.
    pub fn text_lines(&self, entity: impl Into<EntityPath>) -> Vec<String> {
        self.rows(entity, component::text())
            .iter()
            .flat_map(|(_, a)| strings(a))
            .collect()
    }
}

/// The valid rows of one component column of a chunk: row id and that row's instances.
fn valid_rows(chunk: &Chunk, list: &ListArray) -> Vec<(RowId, ArrayRef)> {
    chunk
        .row_ids()
        .enumerate()
        .filter(|&(i, _)| i < list.len() && list.is_valid(i))
        .map(|(i, row)| (row, list.value(i)))
        .collect()
}

/// The strings of one row's instances (labels, node ids, text); none if they are not text.
fn strings(a: &ArrayRef) -> Vec<String> {
    if let Some(s) = a.as_any().downcast_ref::<StringArray>() {
        (0..s.len())
            .filter(|&i| s.is_valid(i))
            .map(|i| s.value(i).to_string())
            .collect()
    } else if let Some(s) = a.as_any().downcast_ref::<LargeStringArray>() {
        (0..s.len())
            .filter(|&i| s.is_valid(i))
            .map(|i| s.value(i).to_string())
            .collect()
    } else {
        Vec::new()
    }
}

/// The `i`-th instance of one row of 2-vectors (graph node positions), if it is one.
fn vec2(a: &ArrayRef, i: usize) -> Option<[f32; 2]> {
    let list = a.as_any().downcast_ref::<FixedSizeListArray>()?;
    if i >= list.len() || !list.is_valid(i) {
        return None;
    }
    let v = list.value(i);
    let v = v.as_any().downcast_ref::<Float32Array>()?;
    (v.len() == 2).then(|| [v.value(0), v.value(1)])
}

/// The `i`-th instance of one row of 3-vectors (box centres), if it is one.
fn vec3(a: &ArrayRef, i: usize) -> Option<[f32; 3]> {
    let list = a.as_any().downcast_ref::<FixedSizeListArray>()?;
    if i >= list.len() || !list.is_valid(i) {
        return None;
    }
    let v = list.value(i);
    let v = v.as_any().downcast_ref::<Float32Array>()?;
    (v.len() == 3).then(|| [v.value(0), v.value(1), v.value(2)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Logger, RerunTarget};
    use capmesh_protocol::messages::robot_to_observer::{RobotState, Status};
    use capmesh_protocol::Message;

    fn status(id: &str, pose: [f64; 3]) -> Message {
        Message::Status(Status {
            robot: id.into(),
            state: RobotState::Idle,
            led: RobotState::Idle.led(),
            pose,
            battery_pct: 80.0,
            team_of: None,
        })
    }

    fn saved(dir: &Path) -> PathBuf {
        let path = dir.join("two.rrd");
        let rec = RerunTarget::Save(path.clone())
            .recording("capmesh_viz_rrd_test")
            .unwrap()
            .unwrap();
        let mut logger = Logger::new(rec).unwrap();
        logger.log(&status("A1", [0.0, 0.0, 0.0])).unwrap();
        logger.log(&status("B1", [4.0, 2.0, 0.0])).unwrap();
        logger.flush_pending().unwrap();
        // A1 moves (its status pose is what is drawn until a body reports).
        logger.log(&status("A1", [1.0, 0.0, 0.0])).unwrap();
        logger.flush_pending().unwrap();
        logger.finish().unwrap();
        path
    }

    #[test]
    fn replay_merges_each_entitys_chunks_and_keeps_every_row() {
        let dir = tempfile::tempdir().unwrap();
        // Many small chunks: a batcher that sends every row as its own chunk (a live run's
        // sends one per entity every few milliseconds).
        let path = dir.path().join("many.rrd");
        let rec = rerun::RecordingStreamBuilder::new("capmesh_viz_rrd_test")
            .batcher_config(rerun::log::ChunkBatcherConfig::ALWAYS_TEST_ONLY)
            .save(&path)
            .unwrap();
        let mut logger = Logger::new(rec).unwrap();
        for i in 0..40 {
            logger.log(&status("A1", [i as f64, 0.0, 0.0])).unwrap();
            logger.flush_pending().unwrap();
        }
        logger.finish().unwrap();
        let before = read(&path).unwrap();

        let (app, id) = first_store(&path).unwrap();
        let (stream, storage) =
            rerun::RecordingStreamBuilder::new(rerun::ApplicationId::try_new(&app).unwrap())
                .recording_id(id)
                .memory()
                .unwrap();
        let replayed = replay(&path, &stream, true).unwrap();
        stream.flush_blocking().unwrap();
        assert!(replayed.sent < replayed.read, "{replayed:?}");
        // What arrived, written out and read back: the same rows, in fewer chunks.
        let out = dir.path().join("replayed.rrd");
        std::fs::write(&out, storage.drain_as_bytes().unwrap()).unwrap();
        let after = read(&out).unwrap();
        let robots = "world/robots";
        assert_eq!(
            after.robot_track("A1"),
            before.robot_track("A1"),
            "the track survives"
        );
        assert_eq!(before.robot_track("A1").len(), 40);
        assert!(after.chunks_of(robots).count() < before.chunks_of(robots).count());
        assert_eq!(after.entity_paths(), before.entity_paths());
    }

    #[test]
    fn the_fleet_reads_back_per_robot() {
        let dir = tempfile::tempdir().unwrap();
        let rec = read(&saved(dir.path())).unwrap();
        assert!(rec.entity_paths().contains("/world/robots"));
        // Both spellings of a path are the same entity. Two batches: A1's second status
        // moved it (no body has reported, so the status pose is drawn).
        assert_eq!(rec.rows_with("world/robots", component::box_centers()), 2);
        assert_eq!(rec.rows_with("/world/robots", component::box_centers()), 2);
        assert_eq!(
            rec.latest_len("world/robots", component::box_centers()),
            Some(2)
        );
        // Every batch has every robot: B1 is in both, though it did not move.
        assert_eq!(rec.robot_rows("A1"), 2);
        assert_eq!(rec.robot_rows("B1"), 2);
        assert_eq!(rec.robot_rows("Z9"), 0);
        assert_eq!(
            rec.robot_track("A1"),
            vec![[0.0, 0.5, 0.0], [1.0, 0.5, 0.0]]
        );
        assert_eq!(rec.robot_track("B1"), vec![[4.0, 0.5, 2.0]; 2]);
        assert_eq!(rec.latest_centres("world/robots").unwrap().len(), 2);
        assert_eq!(rec.graph_counts("teams/A1/robot_layer"), None);
        assert!(rec.text_lines("events").is_empty());
    }

    #[test]
    fn bad_files_are_errors_that_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.rrd");
        let empty = dir.path().join("empty.rrd");
        std::fs::write(&empty, b"").unwrap();
        let text = dir.path().join("text.rrd");
        std::fs::write(&text, b"hello, this is not a recording at all").unwrap();
        let good = saved(dir.path());
        let bytes = std::fs::read(&good).unwrap();
        let cut = dir.path().join("cut.rrd");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        for (path, says) in [
            (&missing, "cannot open"),
            (&empty, "not an .rrd"),
            (&text, "not a rerun recording"),
            (&cut, "cut short"),
        ] {
            let err = read(path).expect_err(&path.display().to_string());
            assert_eq!(&err.path, path);
            let msg = err.to_string();
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            assert!(msg.contains(says), "{msg}");
        }
    }
}
