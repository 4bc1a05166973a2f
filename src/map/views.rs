//! View selection: per track, up to K views that together see the object from as many directions as
//! possible, preferring views where it covers more pixels, so the fit's cost does not grow with the length
//! of the recording.

use nalgebra::Vector3;

/// One candidate view of a track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCandidate {
    /// Frame index.
    pub frame: usize,
    /// Unit direction from the object toward the camera centre, world frame.
    pub direction: Vector3<f64>,
    /// Valid depth pixels of the object in this view.
    pub pixels: usize,
}

/// Greedy max-min selection: the view with the most pixels first, then repeatedly the view that maximizes
/// (smallest angle to the views already chosen, radians) × √(pixels / most pixels). Returns indices into
/// `candidates`, in selection order; at most `k` of them.
pub fn select_views(candidates: &[ViewCandidate], k: usize) -> Vec<usize> {
    let Some(max_pixels) = candidates.iter().map(|c| c.pixels).max() else {
        return Vec::new();
    };
    let max_pixels = max_pixels.max(1) as f64;
    let mut chosen: Vec<usize> = Vec::new();
    let mut min_angle = vec![f64::INFINITY; candidates.len()];
    while chosen.len() < k.min(candidates.len()) {
        let next = candidates
            .iter()
            .enumerate()
            .filter(|(i, _)| !chosen.contains(i))
            .map(|(i, c)| {
                let area = (c.pixels as f64 / max_pixels).sqrt();
                // Before the first pick every angle is "infinite": rank by area alone.
                let angle = if chosen.is_empty() { 1.0 } else { min_angle[i] };
                (i, angle * area)
            })
            .fold(None, |best: Option<(usize, f64)>, x| match best {
                Some(b) if b.1 >= x.1 => Some(b),
                _ => Some(x),
            });
        let Some((next, _)) = next else {
            break;
        };
        chosen.push(next);
        let d = candidates[next].direction;
        for (i, c) in candidates.iter().enumerate() {
            let angle = c.direction.dot(&d).clamp(-1.0, 1.0).acos();
            min_angle[i] = min_angle[i].min(angle);
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(frame: usize, angle_deg: f64, pixels: usize) -> ViewCandidate {
        let a = angle_deg.to_radians();
        ViewCandidate {
            frame,
            direction: Vector3::new(a.cos(), a.sin(), 0.0),
            pixels,
        }
    }

    #[test]
    fn spreads_views_around_the_object() {
        // 36 views on a full orbit, the largest at 0°: four picks must be about 90° apart.
        let views: Vec<ViewCandidate> = (0..36)
            .map(|i| view(i, i as f64 * 10.0, if i == 0 { 1200 } else { 1000 }))
            .collect();
        let picked = select_views(&views, 4);
        assert_eq!(picked[0], 0);
        let mut angles: Vec<f64> = picked.iter().map(|&i| i as f64 * 10.0).collect();
        angles.sort_by(f64::total_cmp);
        for w in angles.windows(2) {
            assert!((w[1] - w[0] - 90.0).abs() <= 10.0, "{angles:?}");
        }
    }

    #[test]
    fn prefers_larger_views_among_equal_directions() {
        let views = vec![view(0, 0.0, 100), view(1, 90.0, 50), view(2, 90.0, 900)];
        assert_eq!(select_views(&views, 2), vec![2, 0]);
        assert_eq!(select_views(&views, 10).len(), 3);
        assert!(select_views(&[], 3).is_empty());
    }
}
