//! One decision's capability matrices as the [`crate::Logger`] draws them, in the manner of
//! the paper's Fig. 14: `C_job`, `C_self` and `C_req` side by side, each an L8 image with its
//! values on the cells, its column names and a title; the rows' names on a strip tinted by
//! domain. Where the cells go is [`crate::layout::matrices`]'.

use crate::style::{darken, domain_color, lighten};
use crate::{capability_image, shared_scale, VizError};
use capmesh_protocol::messages::robot_to_observer::Matrices;
use capmesh_protocol::CapabilityRows;
use rerun::{AsComponents, EntityPath, Image, Points2D};

/// Draws one decision's `C_job`, `C_self` and `C_req` under `base` side by side (Fig. 14):
/// each an L8 image (one pixel per entry, one scale for the three), its values as
/// labels on the cells, the column names above it and a title; the rows' domain and
/// level left of `C_job`. An empty matrix is cleared. Every entity goes through `log_at`
/// (the logger's, which sets the simulated time first).
pub(crate) fn log_matrices(
    log_at: &dyn Fn(EntityPath, &dyn AsComponents) -> Result<(), VizError>,
    base: EntityPath,
    m: &Matrices,
    job: &str,
    agent: &str,
) -> Result<(), VizError> {
    use crate::layout::matrices::{
        cell_centre, origin_x, COLUMNS, HEADER_Y, ROW_STRIP_WIDTH, ROW_STRIP_X, TITLE_Y,
    };
    let (c_job, c_self, c_req) = (rows(&m.c_job), rows(&m.c_self), rows(&m.c_req));
    let scale = shared_scale([&c_job[..], &c_self[..], &c_req[..]]);
    let titles = [
        format!("C_job: what {job} needs"),
        format!("C_self: what {agent} has"),
        format!("C_req: what {agent} lacks"),
    ];
    for (i, (name, matrix)) in [("c_job", &c_job), ("c_self", &c_self), ("c_req", &c_req)]
        .into_iter()
        .enumerate()
    {
        let path = base.join(&EntityPath::from_single_string(name));
        if matrix.is_empty() {
            log_at(path, &rerun::Clear::recursive())?;
            continue;
        }
        let img = capability_image(matrix, scale);
        log_at(
            path.clone(),
            &[
                &rerun::Transform3D::from_translation([origin_x(i), 0.0, 0.0]) as &dyn AsComponents,
                &Image::from_l8(img.luminance.clone(), [img.width as u32, img.height as u32]),
            ],
        )?;
        // The values, each on its cell (dark text on the label's light box reads on
        // any grey).
        let mut centres = Vec::new();
        let mut values = Vec::new();
        for (r, row) in matrix.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                centres.push(cell_centre(r, c));
                values.push(v.to_string());
            }
        }
        let n = values.len();
        log_at(
            path.join(&EntityPath::from_single_string("values")),
            &Points2D::new(centres)
                .with_labels(values)
                .with_colors(vec![[20, 20, 20, 255]; n])
                .with_radii([0.02])
                .with_show_labels(true),
        )?;
        let mut header: Vec<[f32; 2]> = (0..COLUMNS.len())
            .map(|c| [c as f32 + 0.5, HEADER_Y])
            .collect();
        let mut header_labels: Vec<String> = COLUMNS.iter().map(|c| c.to_string()).collect();
        header.push([COLUMNS.len() as f32 / 2.0, TITLE_Y]);
        header_labels.push(titles[i].clone());
        log_at(
            path.join(&EntityPath::from_single_string("columns")),
            &Points2D::new(header)
                .with_labels(header_labels)
                .with_colors(vec![[30, 30, 30, 255]; COLUMNS.len() + 1])
                .with_radii([0.02])
                .with_show_labels(true),
        )?;
    }
    let row_names: Vec<String> = m
        .c_job
        .rows
        .iter()
        .map(|r| format!("{}, s={}", r.domain, r.level))
        .collect();
    // The row names on a strip left of C_job, each row tinted by its domain, the names
    // in a dark shade of it.
    let tints: Vec<[u8; 4]> = m
        .c_job
        .rows
        .iter()
        .map(|r| lighten(domain_color(r.domain)))
        .collect();
    let width = ROW_STRIP_WIDTH as usize;
    let strip: Vec<u8> = tints
        .iter()
        .flat_map(|t| std::iter::repeat_n([t[0], t[1], t[2]], width).flatten())
        .collect();
    let rows_path = base.join(&EntityPath::from_single_string("rows"));
    if row_names.is_empty() {
        log_at(rows_path, &rerun::Clear::recursive())?;
    } else {
        log_at(
            rows_path.clone(),
            &[
                &rerun::Transform3D::from_translation([ROW_STRIP_X, 0.0, 0.0]) as &dyn AsComponents,
                &Image::from_rgb24(strip, [width as u32, row_names.len() as u32]),
            ],
        )?;
        log_at(
            rows_path.join(&EntityPath::from_single_string("names")),
            &Points2D::new((0..row_names.len()).map(|r| [ROW_STRIP_WIDTH / 2.0, r as f32 + 0.5]))
                .with_labels(row_names)
                .with_colors(
                    m.c_job
                        .rows
                        .iter()
                        .map(|r| darken(domain_color(r.domain)))
                        .collect::<Vec<_>>(),
                )
                .with_radii([0.02])
                .with_show_labels(true),
        )?;
    }
    Ok(())
}

/// `CapabilityRows` as the `[s, q, x, y, z]` rows of [`capability_image`].
fn rows(c: &CapabilityRows) -> Vec<[i64; 5]> {
    c.rows
        .iter()
        .map(|r| {
            [
                r.level as i64,
                r.quantity as i64,
                r.position[0] as i64,
                r.position[1] as i64,
                r.position[2] as i64,
            ]
        })
        .collect()
}
