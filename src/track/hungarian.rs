//! Minimum-cost assignment (Hungarian algorithm, Kuhn–Munkres with potentials, O(n²m)).

/// Assigns each row of an `rows × cols` cost matrix (row-major, `rows ≤ cols`) to a distinct column so that
/// the total cost is minimal. Returns the column of each row. Costs must be finite.
pub fn assign(costs: &[f64], rows: usize, cols: usize) -> Vec<usize> {
    assert!(
        rows <= cols && costs.len() == rows * cols,
        "assignment needs rows ≤ cols and a full matrix"
    );
    // 1-based arrays as in the classic formulation; column 0 is a sentinel.
    let inf = f64::INFINITY;
    let mut u = vec![0.0; rows + 1];
    let mut v = vec![0.0; cols + 1];
    let mut p = vec![0usize; cols + 1];
    let mut way = vec![0usize; cols + 1];
    for i in 1..=rows {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![inf; cols + 1];
        let mut used = vec![false; cols + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=cols {
                if !used[j] {
                    let cur = costs[(i0 - 1) * cols + (j - 1)] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=cols {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut result = vec![0usize; rows];
    for j in 1..=cols {
        if p[j] != 0 {
            result[p[j] - 1] = j - 1;
        }
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(costs: &[f64], rows: usize, cols: usize) -> f64 {
        fn rec(r: usize, rows: usize, cols: usize, used: &mut Vec<bool>, costs: &[f64]) -> f64 {
            if r == rows {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for c in 0..cols {
                if !used[c] {
                    used[c] = true;
                    best = best.min(costs[r * cols + c] + rec(r + 1, rows, cols, used, costs));
                    used[c] = false;
                }
            }
            best
        }
        rec(0, rows, cols, &mut vec![false; cols], costs)
    }

    #[test]
    fn optimal_on_random_matrices() {
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as f64 / (1u64 << 31) as f64
        };
        for (rows, cols) in [(1, 1), (2, 3), (3, 3), (4, 6), (5, 5)] {
            for _ in 0..20 {
                let costs: Vec<f64> = (0..rows * cols).map(|_| next()).collect();
                let a = assign(&costs, rows, cols);
                let mut seen = std::collections::HashSet::new();
                assert!(
                    a.iter().all(|c| seen.insert(*c)),
                    "columns must be distinct"
                );
                let total: f64 = a
                    .iter()
                    .enumerate()
                    .map(|(r, &c)| costs[r * cols + c])
                    .sum();
                assert!((total - brute_force(&costs, rows, cols)).abs() < 1e-12);
            }
        }
    }
}
