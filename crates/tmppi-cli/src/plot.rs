//! Pictures of a task's map: obstacles, track, trajectory, sampled rollouts and plans.

use std::path::Path;

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use tmppi::Real;

use crate::style::{FAMILY, colour_of, drawing_error, render};

/// Height of the legend strip above the map, as a share of the map's half size.
const LEGEND_STRIP: f64 = 0.3;
/// The sampled rollouts and the plan at one step.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// The step.
    pub step: usize,
    /// Where the vehicle was.
    pub position: [Real; 2],
    /// A few sampled rollouts (positions).
    pub rollouts: Vec<Vec<[Real; 2]>>,
    /// The plan's rollout (positions).
    pub plan: Vec<[Real; 2]>,
}

/// Everything on a map picture.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// The square shown: the map's, or the smallest square around it.
    view: tmppi_envs::bounds::Bounds,
    obstacle_radius: Real,
    obstacles: Vec<[Real; 2]>,
    /// Paths of the moving obstacles (the first ones).
    obstacle_paths: Vec<Vec<[Real; 2]>>,
    goal: Option<([Real; 2], Real)>,
    start: Option<[Real; 2]>,
    /// Centre-line (x, y, θ) and lane half-width.
    track: Option<(Vec<[Real; 3]>, Real)>,
    trajectory: Vec<[Real; 2]>,
    /// Further labelled paths (e.g. one per method).
    paths: Vec<(String, Vec<[Real; 2]>)>,
    snapshots: Vec<Snapshot>,
    title: String,
}

impl Scene {
    /// An empty map, shown as the smallest square around it, with obstacles of
    /// `radius`.
    pub fn new(map: tmppi_envs::bounds::Bounds, obstacle_radius: Real) -> Self {
        Self {
            view: map.square_around(),
            obstacle_radius,
            ..Default::default()
        }
    }

    /// The scene of a task's map: its size, goal and lane, with discs of
    /// `obstacle_radius`.
    pub fn of_map(map: &tmppi_envs::task::MapView, obstacle_radius: Real) -> Self {
        let mut scene = Self::new(map.bounds, obstacle_radius);
        if let Some((goal, tolerance)) = map.goal {
            scene = scene.with_goal(goal, tolerance);
        }
        if let Some((centre, half_width)) = &map.lane {
            scene = scene.with_track(centre.clone(), *half_width);
        }
        scene
    }

    /// Adds the goal region.
    pub fn with_goal(mut self, goal: [Real; 2], radius: Real) -> Self {
        self.goal = Some((goal, radius));
        self
    }
    /// Adds the track.
    pub fn with_track(mut self, centre: Vec<[Real; 3]>, half_width: Real) -> Self {
        self.track = Some((centre, half_width));
        self
    }
    /// Sets the obstacles (initial centres) and the paths of the moving ones.
    pub fn with_obstacles(mut self, centres: Vec<[Real; 2]>, paths: Vec<Vec<[Real; 2]>>) -> Self {
        self.obstacles = centres;
        self.obstacle_paths = paths;
        self
    }
    /// Sets the start.
    pub fn with_start(mut self, start: [Real; 2]) -> Self {
        self.start = Some(start);
        self
    }
    /// Sets the driven trajectory.
    pub fn with_trajectory(mut self, trajectory: Vec<[Real; 2]>) -> Self {
        self.trajectory = trajectory;
        self
    }
    /// Adds a labelled path.
    pub fn with_path(mut self, label: String, path: Vec<[Real; 2]>) -> Self {
        self.paths.push((label, path));
        self
    }
    /// Sets the snapshots.
    pub fn with_snapshots(mut self, snapshots: Vec<Snapshot>) -> Self {
        self.snapshots = snapshots;
        self
    }
    /// Sets the title.
    pub fn with_title(mut self, title: String) -> Self {
        self.title = title;
        self
    }
}

fn circle(c: [Real; 2], r: Real) -> Vec<(f64, f64)> {
    (0..48)
        .map(|i| {
            let a = i as f64 / 48.0 * std::f64::consts::TAU;
            (
                c[0] as f64 + r as f64 * a.cos(),
                c[1] as f64 + r as f64 * a.sin(),
            )
        })
        .collect()
}

/// The unsigned area of a closed polygon (shoelace formula).
fn area_of(polygon: &[(f64, f64)]) -> f64 {
    let n = polygon.len();
    let twice: f64 = (0..n)
        .map(|i| {
            let (a, b) = (polygon[i], polygon[(i + 1) % n]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum();
    twice.abs() / 2.0
}

fn points(p: &[[Real; 2]]) -> Vec<(f64, f64)> {
    p.iter().map(|q| (q[0] as f64, q[1] as f64)).collect()
}

/// Draws `scene` to `stem.png` and `stem.svg`.
pub fn draw_scene(scene: &Scene, stem: &Path) -> Result<()> {
    // A strip above the map holds the legend, so it never hides part of the map; the
    // canvas is taller by that much so the map keeps its aspect ratio.
    let size = (1000, (1000.0 + 915.0 * LEGEND_STRIP / 2.0) as u32);
    render!(stem, size, draw_on(scene))
}

/// The map's chart: metres on both axes.
type MapChart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The racing lane: grey between its two boundaries, and the centre-line.
fn draw_lane<DB: DrawingBackend>(
    chart: &mut MapChart<'_, DB>,
    centre: &[[Real; 3]],
    half_width: Real,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = drawing_error::<DB::ErrorType>;
    let grey = RGBColor(120, 120, 120);
    let offset = |side: f64| -> Vec<(f64, f64)> {
        let mut line: Vec<(f64, f64)> = centre
            .iter()
            .map(|p| {
                let (s, c) = (p[2] as f64).sin_cos();
                let w = side * half_width as f64;
                (p[0] as f64 - s * w, p[1] as f64 + c * w)
            })
            .collect();
        line.push(line[0]);
        line
    };
    // The lane is the region between the two boundaries: fill the outer one grey,
    // then the inner one white.
    let (mut outer, mut inner) = (offset(1.0), offset(-1.0));
    if area_of(&outer) < area_of(&inner) {
        std::mem::swap(&mut outer, &mut inner);
    }
    chart
        .draw_series(std::iter::once(Polygon::new(
            outer,
            RGBColor(232, 232, 232).filled(),
        )))
        .map_err(err)?;
    chart
        .draw_series(std::iter::once(Polygon::new(inner, WHITE.filled())))
        .map_err(err)?;
    for side in [1.0, -1.0] {
        chart
            .draw_series(LineSeries::new(offset(side), grey.stroke_width(1)))
            .map_err(err)?;
    }
    let mut centre_line: Vec<(f64, f64)> =
        centre.iter().map(|p| (p[0] as f64, p[1] as f64)).collect();
    centre_line.push(centre_line[0]);
    chart
        .draw_series(LineSeries::new(
            centre_line,
            RGBColor(200, 200, 200).stroke_width(1),
        ))
        .map_err(err)?
        .label("centre-line and lane")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], grey));
    Ok(())
}

/// The sampled rollouts and the plan at each snapshot step, labelled with the step;
/// The obstacles (the moving ones orange, at their start) and the moving ones' paths
/// to where they ended.
fn draw_obstacles<DB: DrawingBackend>(chart: &mut MapChart<'_, DB>, scene: &Scene) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = drawing_error::<DB::ErrorType>;
    let grey = RGBColor(120, 120, 120);
    let moving = scene.obstacle_paths.len();
    let orange = RGBColor(230, 120, 20);
    chart
        .draw_series(scene.obstacles.iter().enumerate().map(|(i, &c)| {
            let colour = if i < moving {
                orange.mix(0.35)
            } else {
                grey.mix(0.6)
            };
            Polygon::new(circle(c, scene.obstacle_radius), colour.filled())
        }))
        .map_err(err)?
        .label(if moving > 0 {
            "obstacles (orange: moving, at start)"
        } else {
            "obstacles"
        })
        .legend(move |(x, y)| {
            Rectangle::new([(x, y - 5), (x + 20, y + 5)], grey.mix(0.6).filled())
        });
    for path in &scene.obstacle_paths {
        chart
            .draw_series(LineSeries::new(points(path), orange.stroke_width(2)))
            .map_err(err)?;
        if let Some(&last) = path.last() {
            chart
                .draw_series(std::iter::once(Polygon::new(
                    circle(last, scene.obstacle_radius),
                    orange.mix(0.8).filled(),
                )))
                .map_err(err)?;
        }
    }
    Ok(())
}

/// The driven trajectory, the other methods' paths (each in its colour) and the start.
fn draw_paths<DB: DrawingBackend>(chart: &mut MapChart<'_, DB>, scene: &Scene) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = drawing_error::<DB::ErrorType>;
    let green = RGBColor(20, 150, 60);
    let blue = RGBColor(20, 60, 200);
    if !scene.trajectory.is_empty() {
        chart
            .draw_series(LineSeries::new(
                points(&scene.trajectory),
                blue.stroke_width(2),
            ))
            .map_err(err)?
            .label("driven trajectory")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2))
            });
    }
    for (i, (label, path)) in scene.paths.iter().enumerate() {
        let colour = colour_of(label, i);
        chart
            .draw_series(LineSeries::new(points(path), colour.stroke_width(2)))
            .map_err(err)?
            .label(label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    if let Some(s) = scene.start {
        chart
            .draw_series(std::iter::once(TriangleMarker::new(
                (s[0] as f64, s[1] as f64),
                9,
                green.filled(),
            )))
            .map_err(err)?
            .label("start")
            .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, green.filled()));
    }
    Ok(())
}

/// `h` is the map's half-size (for the label offset).
fn draw_snapshots<DB: DrawingBackend>(
    chart: &mut MapChart<'_, DB>,
    snapshots: &[Snapshot],
    h: f64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = drawing_error::<DB::ErrorType>;
    let light_blue = RGBColor(100, 150, 230);
    let red = RGBColor(210, 30, 30);
    for (i, snap) in snapshots.iter().enumerate() {
        for rollout in &snap.rollouts {
            let mut line = vec![(snap.position[0] as f64, snap.position[1] as f64)];
            line.extend(points(rollout));
            let series = chart
                .draw_series(LineSeries::new(line, light_blue.mix(0.5).stroke_width(1)))
                .map_err(err)?;
            if i == 0 && std::ptr::eq(rollout, &snap.rollouts[0]) {
                series
                    .label("sampled rollouts (at snapshot steps)")
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], light_blue));
            }
        }
        let mut line = vec![(snap.position[0] as f64, snap.position[1] as f64)];
        line.extend(points(&snap.plan));
        let series = chart
            .draw_series(LineSeries::new(line, red.stroke_width(2)))
            .map_err(err)?;
        if i == 0 {
            series
                .label("MPPI plan (at snapshot steps)")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], red.stroke_width(2))
                });
        }
        chart
            .draw_series(std::iter::once(Text::new(
                format!("t={}", snap.step),
                (
                    snap.position[0] as f64 + 0.02 * h,
                    snap.position[1] as f64 - 0.02 * h,
                ),
                (FAMILY, 14),
            )))
            .map_err(err)?;
    }
    Ok(())
}

fn draw_on<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, scene: &Scene) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = drawing_error::<DB::ErrorType>;
    area.fill(&WHITE).map_err(err)?;
    let (lo, hi) = (scene.view.lo.map(f64::from), scene.view.hi.map(f64::from));
    // Half the side of the square shown, and the top of the legend strip above it.
    let h = (hi[0] - lo[0]) / 2.0;
    let top = (lo[1] + hi[1]) / 2.0 + h * (1.0 + LEGEND_STRIP);
    let mut chart = ChartBuilder::on(area)
        .caption(&scene.title, (FAMILY, 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(lo[0]..hi[0], lo[1]..top)
        .map_err(err)?;
    chart
        .configure_mesh()
        .y_label_formatter(&|y| {
            if *y > hi[1] {
                String::new()
            } else {
                format!("{y:.0}")
            }
        })
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FAMILY, 16))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()
        .map_err(err)?;

    // The legend strip: blank, and the map's edge below it.
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(lo[0], hi[1]), (hi[0], top)],
            WHITE.filled(),
        )))
        .map_err(err)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(lo[0], hi[1]), (hi[0], hi[1])],
            BLACK.stroke_width(1),
        )))
        .map_err(err)?;
    if let Some((centre, half_width)) = &scene.track {
        draw_lane(&mut chart, centre, *half_width)?;
    }

    draw_obstacles(&mut chart, scene)?;

    let green = RGBColor(20, 150, 60);
    if let Some((goal, r)) = scene.goal {
        chart
            .draw_series(std::iter::once(Polygon::new(
                circle(goal, r),
                green.mix(0.5).filled(),
            )))
            .map_err(err)?
            .label("goal")
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, green.filled()));
    }

    draw_snapshots(&mut chart, &scene.snapshots, h)?;

    draw_paths(&mut chart, scene)?;

    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    area.present().map_err(err)?;
    Ok(())
}
