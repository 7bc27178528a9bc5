//! The viewer's layout: the rerun blueprint [`crate::Logger::new`] sends with every
//! recording and stream, so the viewer opens on a designed layout instead of rerun's
//! automatic one.
//!
//! ```text
//! ┌ Fleet ──────────────────────────────┬──────────────────────────────────────┐
//! │                                     │ latest team: robot layer │ job layer │
//! │  Floor (3D): robots by LED state,   ├──────────────────────────────────────┤
//! │  towers stacked, tables, boxes,     │ decisions and favors (text log)      │
//! │  each job's site                    ├──────────────────────────────────────┤
//! ├─────────────────────────────────────┤ Phase 1 ms │ jobs done │ boxes placed│
//! │  LED legend                         │                                      │
//! ├ Matrices (Fig. 14) ─────────────────┴──────────────────────────────────────┤
//! │  C_job │ C_self │ C_req of the latest decision, rows and columns labelled   │
//! ├ Metrics ───────────────────────────────────────────────────────────────────┤
//! │  every scalar of `metrics/`                                                │
//! └────────────────────────────────────────────────────────────────────────────┘
//! ```
//!
//! Every view's contents are one plain subtree or exact entity paths of
//! [`crate::paths`] (no mid-path wildcards); [`VIEWS`] lists them, and a test checks
//! that a recording has data under each. The time panel follows `sim_time` (collapsed to its
//! time line); the blueprint and selection panels start collapsed. [`send`] opens on any tab
//! ([`Tab`]).

use crate::paths::{self, SIM_TIME};
use rerun::blueprint::{
    Blueprint, BlueprintPanel, ContainerLike, GraphView, Horizontal, SelectionPanel, Spatial2DView,
    Spatial3DView, Tabs, TextLogView, TimePanel, TimeSeriesView, Vertical,
};

/// One view of the layout: its name, its space origin and the entity paths it shows (each an
/// exact path or `path/**`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewSpec {
    /// The name the viewer shows on the view's tab.
    pub name: &'static str,
    /// Rerun's view class (`3D`, `2D`, `Graph`, `TextLog`, `TimeSeries`).
    pub class: &'static str,
    /// The space origin.
    pub origin: &'static str,
    /// What it shows: exact entity paths, or a subtree as `path/**`.
    pub contents: &'static [&'static str],
}

/// The floor.
pub const FLOOR: ViewSpec = ViewSpec {
    name: "Floor: robots by LED state, towers, job sites",
    class: "3D",
    origin: "/world",
    contents: &["/world/**"],
};
/// What the LED colours mean.
pub const LEGEND: ViewSpec = ViewSpec {
    name: "LED legend (hover a robot for its state)",
    class: "Graph",
    origin: "/legend",
    contents: &["$origin/**"],
};
/// The latest team's robot layer.
pub const ROBOT_LAYER: ViewSpec = ViewSpec {
    name: "Team: robot layer",
    class: "Graph",
    origin: paths::SELECTED_ROBOT_LAYER,
    contents: &["$origin/**"],
};
/// The latest team's job layer.
pub const JOB_LAYER: ViewSpec = ViewSpec {
    name: "Team: job layer",
    class: "Graph",
    origin: paths::SELECTED_JOB_LAYER,
    contents: &["$origin/**"],
};
/// Phase 1 records and favor traffic.
pub const LOG: ViewSpec = ViewSpec {
    name: "Decisions and favors",
    class: "TextLog",
    origin: "/",
    contents: &[paths::DECISIONS, paths::EVENTS],
};
/// Phase 1 time.
pub const PHASE1: ViewSpec = ViewSpec {
    name: "Phase 1 (ms)",
    class: "TimeSeries",
    origin: paths::PHASE1_MS,
    contents: &["$origin/**"],
};
/// Jobs done.
pub const JOBS_DONE: ViewSpec = ViewSpec {
    name: "Jobs done",
    class: "TimeSeries",
    origin: paths::JOBS_DONE,
    contents: &["$origin/**"],
};
/// Boxes placed, per team.
pub const BOXES_PLACED: ViewSpec = ViewSpec {
    name: "Boxes placed",
    class: "TimeSeries",
    origin: paths::BOXES_PLACED,
    contents: &["$origin/**"],
};
/// The latest decision's matrices.
pub const MATRICES: ViewSpec = ViewSpec {
    name: "Matrices (Fig. 14): C_job, C_self, C_req of the latest decision",
    class: "2D",
    origin: paths::SELECTED_MATRICES,
    contents: &["$origin/**"],
};
/// Every metric.
pub const METRICS: ViewSpec = ViewSpec {
    name: "All metrics",
    class: "TimeSeries",
    origin: "/metrics",
    contents: &["$origin/**"],
};

/// Every view of the layout, in the order of [`blueprint`].
pub const VIEWS: [ViewSpec; 10] = [
    FLOOR,
    LEGEND,
    ROBOT_LAYER,
    JOB_LAYER,
    LOG,
    PHASE1,
    JOBS_DONE,
    BOXES_PLACED,
    MATRICES,
    METRICS,
];

/// The names of the tabs, in order (the second and third are their one view's name).
pub const TABS: [&str; 3] = ["Fleet", MATRICES.name, METRICS.name];

/// A tab of the layout, to open the viewer on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Tab {
    /// The floor, the latest team, the log and the metrics.
    #[default]
    Fleet,
    /// The latest decision's matrices.
    Matrices,
    /// Every metric.
    Metrics,
}

impl std::str::FromStr for Tab {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "fleet" => Ok(Tab::Fleet),
            "matrices" => Ok(Tab::Matrices),
            "metrics" => Ok(Tab::Metrics),
            other => Err(format!(
                "unknown tab `{other}` (expected fleet, matrices or metrics)"
            )),
        }
    }
}

/// Visual bounds of a 2D or graph view, from `([min_x, min_y], [max_x, max_y])`.
fn bounds(
    (lo, hi): ([f32; 2], [f32; 2]),
) -> rerun::external::re_sdk_types::blueprint::archetypes::VisualBounds2D {
    use rerun::external::re_sdk_types::blueprint::archetypes::VisualBounds2D;
    VisualBounds2D::new(rerun::datatypes::Range2D {
        x_range: [lo[0] as f64, hi[0] as f64].into(),
        y_range: [lo[1] as f64, hi[1] as f64].into(),
    })
}

/// A team's graph layer, its nodes where the logger placed them, in fixed `view_bounds`
/// (`layout`'s module doc says why).
fn graph(spec: &ViewSpec, view_bounds: ([f32; 2], [f32; 2])) -> ContainerLike {
    use rerun::blueprint::components::Enabled;
    use rerun::external::re_sdk_types::blueprint::archetypes::{
        ForceCenter, ForceCollisionRadius, ForceLink, ForceManyBody, ForcePosition,
    };
    let off = || Enabled::from(false);
    // The logger places every node (`logger`'s graph layout): no force moves them, so the
    // labels stay where they were laid out, apart.
    GraphView::new(spec.name)
        .with_origin(spec.origin)
        .with_contents(spec.contents.iter().copied())
        .with_force_link(&ForceLink::new().with_enabled(off()))
        .with_force_many_body(&ForceManyBody::new().with_enabled(off()))
        .with_force_position(&ForcePosition::new().with_enabled(off()))
        .with_force_collision_radius(&ForceCollisionRadius::new().with_enabled(off()))
        .with_force_center(&ForceCenter::new().with_enabled(off()))
        .with_visual_bounds(&bounds(view_bounds))
        .into()
}

/// The legend: a graph of unconnected nodes, one label per LED class (placed by the logger,
/// naming the colour and what it means, in that colour).
fn legend_view() -> ContainerLike {
    let [w, h] = crate::layout::legend_bounds();
    GraphView::new(LEGEND.name)
        .with_origin(LEGEND.origin)
        .with_contents(LEGEND.contents.iter().copied())
        .with_visual_bounds(&bounds(([-w / 2.0, -h / 2.0], [w / 2.0, h / 2.0])))
        .into()
}

fn series(spec: &ViewSpec) -> ContainerLike {
    TimeSeriesView::new(spec.name)
        .with_origin(spec.origin)
        .with_contents(spec.contents.iter().copied())
        .into()
}

/// Sends the layout (module doc), opening on `tab`, to `rec`, and makes it the active and
/// default one of the application; the [`crate::Logger`] does, when it is created.
///
/// Rerun's Rust blueprint API has no setter for some view properties (the time axis of a
/// plot, the columns of a text log, the bounds of a 2D view): the layout is built with that
/// API, captured, and sent with those properties logged into the same blueprint.
pub fn send(rec: &rerun::RecordingStream, tab: Tab) -> Result<(), crate::VizError> {
    use rerun::external::re_log_types::LogMsg;
    let (blueprint, properties) = build(tab);
    let app = rec
        .store_info()
        .map(|i| i.application_id().clone())
        .unwrap_or_else(|| rerun::ApplicationId::from("capmesh"));
    let (capture, storage) = rerun::RecordingStreamBuilder::new(app.clone()).memory()?;
    blueprint.send(&capture, rerun::blueprint::BlueprintActivation::default())?;
    let mut msgs = Vec::new();
    let mut activation = None;
    for m in storage.take() {
        match m {
            LogMsg::BlueprintActivationCommand(c) => activation = Some(c),
            m if m.store_id().is_blueprint() => msgs.push(m),
            _ => {}
        }
    }
    let Some(activation) = activation else {
        return Err(crate::VizError::Flush(
            "the layout was not captured (no activation)".into(),
        ));
    };
    let (extra, extra_storage) = rerun::RecordingStreamBuilder::new(app)
        .recording_id(activation.blueprint_id.recording_id().clone())
        .blueprint()
        .memory()?;
    extra.set_time_sequence("blueprint", 0);
    for p in &properties {
        extra.log_serialized_batches(p.path.as_str(), false, p.batches.iter().cloned())?;
    }
    msgs.extend(
        extra_storage
            .take()
            .into_iter()
            .filter(|m| matches!(m, LogMsg::ArrowMsg(id, _) if *id == activation.blueprint_id)),
    );
    rec.send_blueprint(msgs, activation);
    Ok(())
}

/// A view property the Rust blueprint API cannot set: the entity path in the blueprint
/// (`view/<id>/<Archetype>`) and its components.
struct Property {
    path: String,
    batches: Vec<rerun::SerializedComponentBatch>,
}

fn property(view: &ContainerLike, archetype: &str, what: &dyn rerun::AsComponents) -> Property {
    let view_path = match view {
        ContainerLike::View(v) => v.blueprint_path().to_string(),
        _ => String::new(),
    };
    Property {
        path: format!("{}/{archetype}", view_path.trim_start_matches('/')),
        batches: what.as_serialized_batches(),
    }
}

/// Every plot shows the whole time line (the x axis does not follow the cursor with a
/// width fixed when the first data arrived).
fn whole_time_axis(view: &ContainerLike) -> Property {
    use rerun::external::re_sdk_types::blueprint::archetypes::TimeAxis;
    use rerun::external::re_sdk_types::blueprint::components::{LinkAxis, TimeRange};
    property(
        view,
        "TimeAxis",
        &TimeAxis::new()
            .with_link(LinkAxis::Independent)
            .with_view_range(TimeRange(rerun::datatypes::TimeRange::EVERYTHING)),
    )
}

/// The log's columns: the time, the level and the text (the entity path is in the text).
fn log_columns(view: &ContainerLike) -> Property {
    use rerun::external::re_sdk_types::blueprint::archetypes::TextLogColumns;
    use rerun::external::re_sdk_types::blueprint::components::TextLogColumn;
    use rerun::external::re_sdk_types::blueprint::datatypes::{
        TextLogColumn as Column, TextLogColumnKind as Kind,
    };
    let col = |kind, visible: bool| {
        TextLogColumn(Column {
            kind,
            visible: visible.into(),
        })
    };
    property(
        view,
        "TextLogColumns",
        &TextLogColumns::new().with_text_log_columns([
            col(Kind::EntityPath, false),
            col(Kind::LogLevel, true),
            col(Kind::Body, true),
        ]),
    )
}

/// The layout (module doc), opening on the fleet, as rerun's blueprint API builds it
/// (without the properties [`send`] adds).
pub fn blueprint() -> Blueprint {
    build(Tab::Fleet).0
}

fn build(tab: Tab) -> (Blueprint, Vec<Property>) {
    use rerun::blueprint::components::PanelState;
    let floor = Spatial3DView::new(FLOOR.name)
        .with_origin(FLOOR.origin)
        .with_contents(FLOOR.contents.iter().copied());
    let legend = legend_view();
    let log: ContainerLike = TextLogView::new(LOG.name)
        .with_origin(LOG.origin)
        .with_contents(LOG.contents.iter().copied())
        .into();
    let (phase1, done, placed) = (series(&PHASE1), series(&JOBS_DONE), series(&BOXES_PLACED));
    let metrics = series(&METRICS);
    let matrices: ContainerLike = Spatial2DView::new(MATRICES.name)
        .with_origin(MATRICES.origin)
        .with_contents(MATRICES.contents.iter().copied())
        .into();
    let properties = vec![
        log_columns(&log),
        property(
            &matrices,
            "VisualBounds2D",
            &bounds(crate::layout::matrices::bounds()),
        ),
        whole_time_axis(&phase1),
        whole_time_axis(&done),
        whole_time_axis(&placed),
        whole_time_axis(&metrics),
    ];
    let side = Vertical::new([
        Horizontal::new([
            graph(&ROBOT_LAYER, crate::layout::robot_layer_bounds()),
            graph(&JOB_LAYER, crate::layout::job_layer_bounds()),
        ])
        .with_column_shares([0.58, 0.42])
        .into(),
        log,
        Horizontal::new([phase1, done, placed]).into(),
    ])
    .with_row_shares([0.5, 0.27, 0.23]);
    let left = Vertical::new([floor.into(), legend]).with_row_shares([0.86, 0.14]);
    let fleet = Horizontal::new([left.into(), side.into()])
        .with_column_shares([0.45, 0.55])
        .with_name(TABS[0]);
    let active = match (tab, &matrices, &metrics) {
        (Tab::Matrices, ContainerLike::View(v), _) | (Tab::Metrics, _, ContainerLike::View(v)) => {
            Some(v.blueprint_path().to_string())
        }
        _ => None,
    };
    let mut tabs = Tabs::new([fleet.into(), matrices, metrics]);
    if let Some(path) = active {
        tabs = tabs.with_active_tab(path);
    }
    let blueprint = Blueprint::new(tabs)
        .with_auto_views(false)
        .with_auto_layout(false)
        .with_blueprint_panel(BlueprintPanel::from_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed))
        .with_time_panel(
            TimePanel::new()
                .with_state(PanelState::Collapsed)
                .with_timeline(SIM_TIME)
                .with_play_state(rerun::blueprint::components::PlayState::Following),
        );
    (blueprint, properties)
}
