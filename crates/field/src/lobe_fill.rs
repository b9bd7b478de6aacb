//! The shared lobe's cells that training rays barely reach, filled from their neighbours.
//!
//! A refit sets each lobe cell from the rays whose slopes fall on it. Slopes that no
//! training ray saw unsaturated are holes: the highlight's core, where every view that
//! looks at it head on saturates, and the slopes that only a held-out frame's corner of the
//! screen reaches. Left alone, a hole keeps the dark value the lobe starts from, and a view
//! that falls on it renders a highlight at a few percent of its brightness (on a Fold4
//! scan, seed 12, 83 pixels of one held-out frame whose lobe cells no training ray reached
//! carried 83% of that frame's error, rendered at a third of their truth). The lobe is one
//! smooth pattern over slopes, so a hole takes the membrane (harmonic) interpolation of the
//! cells around it, and a cell seen by a ray or two leans on its neighbours as much as on
//! its rays.

/// A cell whose rays' bilinear weights add up to at least this keeps its refit value; a
/// cell below it is blended with its neighbours (fully, when no ray reached it).
pub const FILL_BELOW_REACH: f64 = 2.0;

/// Gauss-Seidel sweeps over the cells to fill per call. A refit starts from the last
/// refit's filled values, so the sweeps of successive refits add up.
pub const FILL_SWEEPS: usize = 200;

/// Fills the under-observed cells of a lobe grid of `n x n` cells (x fastest) in place.
///
/// `values` are the cells' values after a refit (the lobe's own values, not raw ones);
/// `reach[c]` the sum of the bilinear weights of the rays on cell `c`. A cell with `reach`
/// of at least [`FILL_BELOW_REACH`] is kept. Each other cell `c` is solved for, by
/// `sweeps` Gauss-Seidel sweeps, as `v_c = (reach_c r_c + FILL_BELOW_REACH m_c) /
/// (reach_c + FILL_BELOW_REACH)`, with `r_c` its refit value and `m_c` the mean of its
/// (up to four) neighbours' values: the minimiser of `sum_c reach_c (v_c - r_c)^2` plus a
/// membrane term over the filled cells. A cell no ray reached is its neighbours' mean.
/// The grid's border is kept as it is: beyond the grid the lobe is its edge value, which
/// every far-off view reads, so the border stays at the dark value the lobe starts from
/// and a fill between the seen slopes and the border fades towards it. Returns how many
/// cells were solved for. Lengths other than `n * n` change nothing.
pub fn fill_unreached(values: &mut [f64], reach: &[f64], n: usize, sweeps: usize) -> usize {
    if n < 2 || values.len() != n * n || reach.len() != n * n {
        return 0;
    }
    let border = |c: usize| {
        let (x, y) = (c % n, c / n);
        x == 0 || y == 0 || x + 1 == n || y + 1 == n
    };
    let open: Vec<usize> = (0..n * n)
        .filter(|&c| reach[c] < FILL_BELOW_REACH && !border(c))
        .collect();
    if (0..n * n).all(|c| reach[c] < FILL_BELOW_REACH) {
        // No cell is known: nothing to fill from.
        return 0;
    }
    let refit: Vec<f64> = open.iter().map(|&c| values[c]).collect();
    for _ in 0..sweeps {
        for (&c, &r) in open.iter().zip(&refit) {
            let (x, y) = (c % n, c / n);
            let mut sum = 0.0;
            let mut count = 0.0;
            if x > 0 {
                sum += values[c - 1];
                count += 1.0;
            }
            if x + 1 < n {
                sum += values[c + 1];
                count += 1.0;
            }
            if y > 0 {
                sum += values[c - n];
                count += 1.0;
            }
            if y + 1 < n {
                sum += values[c + n];
                count += 1.0;
            }
            let w = reach[c].max(0.0);
            values[c] = (w * r + FILL_BELOW_REACH * sum / count) / (w + FILL_BELOW_REACH);
        }
    }
    open.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hole_in_a_plateau_takes_the_plateau_value() {
        let n = 21;
        let mut values = vec![3.0; n * n];
        let mut reach = vec![10.0; n * n];
        for y in 8..13 {
            for x in 8..13 {
                values[x + n * y] = 0.0025;
                reach[x + n * y] = 0.0;
            }
        }
        let filled = fill_unreached(&mut values, &reach, n, 200);
        assert_eq!(filled, 25);
        for v in &values {
            assert!((v - 3.0).abs() < 1e-6, "{v}");
        }
    }

    #[test]
    fn a_ramp_with_holes_is_filled_along_the_ramp_and_known_cells_stay() {
        let n = 31;
        let ramp = |x: usize, y: usize| 0.5 + 0.1 * x as f64 + 0.05 * y as f64;
        let mut values = vec![0.0; n * n];
        let mut reach = vec![5.0; n * n];
        for y in 0..n {
            for x in 0..n {
                let inner = x > 0 && y > 0 && x + 1 < n && y + 1 < n;
                let hole = inner
                    && ((x + 3 * y) % 7 == 0 || (10..16).contains(&x) && (4..20).contains(&y));
                values[x + n * y] = if hole { 0.0025 } else { ramp(x, y) };
                if hole {
                    reach[x + n * y] = 0.0;
                }
            }
        }
        let before = values.clone();
        fill_unreached(&mut values, &reach, n, 2000);
        for y in 0..n {
            for x in 0..n {
                let c = x + n * y;
                if reach[c] >= FILL_BELOW_REACH {
                    assert_eq!(values[c], before[c], "known cell {x},{y} moved");
                } else {
                    assert!(
                        (values[c] - ramp(x, y)).abs() < 1e-3,
                        "cell {x},{y}: {} against {}",
                        values[c],
                        ramp(x, y)
                    );
                }
            }
        }
    }

    #[test]
    fn a_cell_seen_by_one_ray_lies_between_its_rays_and_its_neighbours() {
        let n = 5;
        let mut values = vec![1.0; n * n];
        let mut reach = vec![4.0; n * n];
        values[12] = 3.0;
        reach[12] = 1.0;
        fill_unreached(&mut values, &reach, n, 10);
        // (1 * 3 + 2 * 1) / (1 + 2)
        assert!((values[12] - 5.0 / 3.0).abs() < 1e-12, "{}", values[12]);
    }

    #[test]
    fn a_grid_no_ray_reached_or_of_the_wrong_size_is_left_alone() {
        let mut values = vec![0.5; 16];
        assert_eq!(fill_unreached(&mut values, &[0.0; 16], 4, 10), 0);
        assert_eq!(fill_unreached(&mut values, &[9.0; 15], 4, 10), 0);
        assert!(values.iter().all(|&v| v == 0.5));
    }
}
