//! End to end through the facade: rasterise a map, clearance, safety cost, geodesic, smoothing and
//! gradient, the way the annotator chains the kernels.

use anyhow::Result;
use cofl::geom::dijkstra_grid::try_dijkstra_grid;
use cofl::geom::distance_transform::{distance_to_free, distance_to_obstacles};
use cofl::geom::filters::{gaussian_filter, sobel_gradient};
use cofl::geom::math::PixelPoint;
use cofl::geom::rasterize::{fill_disc, fill_rect, fill_thick_line};
use ndarray::Array2;

#[test]
fn geodesic_descends_to_the_goal_and_avoids_obstacles() -> Result<()> {
    let n = 96;
    let mut free = Array2::from_elem((n, n), false);
    fill_rect(
        &mut free.view_mut(),
        PixelPoint::new(2.0, 2.0),
        PixelPoint::new(94.0, 94.0),
        true,
    )?;
    fill_thick_line(
        &mut free.view_mut(),
        PixelPoint::new(48.0, 0.0),
        PixelPoint::new(48.0, 70.0),
        4.0,
        false,
    )?;
    fill_disc(
        &mut free.view_mut(),
        PixelPoint::new(25.0, 60.0),
        8.0,
        false,
    )?;
    let mut goal = Array2::from_elem((n, n), false);
    fill_disc(&mut goal.view_mut(), PixelPoint::new(80.0, 15.0), 3.0, true)?;

    let clearance = distance_to_obstacles(&free.view())?;
    let cost = clearance.mapv(|d| 1.0 + 2.0 * (5.0 - d).max(0.0));
    let geo = try_dijkstra_grid(&free.view(), &cost.view(), &goal.view())?;
    let dpix = geo.path_length_along_pred();

    let start = (10, 10); // left of the wall: the route must go around its lower end
    let path = geo.path_to_source(start);
    assert!(path.len() > 1);
    assert!(path.iter().all(|&c| free[c]));
    assert!(
        path.iter().any(|&(r, _)| r >= 70),
        "the path goes around the wall"
    );
    assert!(goal[*path.last().expect("non-empty")]);
    // Costs are >= 1, so the cost-weighted distance is at least the geometric length.
    for ((c, &d), &l) in geo.dist.indexed_iter().zip(dpix.iter()) {
        if d.is_finite() {
            assert!(d + 1e-9 >= l, "{c:?}");
        }
    }

    // The smoothed potential's gradient points away from the goal along the path.
    let dobs = distance_to_free(&free.view())?;
    let bmax = geo
        .dist
        .iter()
        .filter(|d| d.is_finite())
        .fold(0.0f64, |a, &b| a.max(b));
    let phi = Array2::from_shape_fn((n, n), |c| {
        if free[c] {
            geo.dist[c] as f32
        } else {
            50.0 * dobs[c] + bmax as f32
        }
    });
    let smooth = gaussian_filter(&phi.view(), 1.0)?;
    let (gx, gy) = sobel_gradient(&smooth.view())?;
    let mut agree = 0;
    for w in path.windows(2).take(path.len().saturating_sub(6)) {
        let (a, b) = (w[0], w[1]);
        let step = ((b.1 as f32 - a.1 as f32), (b.0 as f32 - a.0 as f32));
        if -(gx[a] * step.0 + gy[a] * step.1) > 0.0 {
            agree += 1;
        }
    }
    assert!(
        agree as f64 >= 0.9 * (path.len() - 6) as f64,
        "{agree} of {}",
        path.len()
    );
    Ok(())
}
