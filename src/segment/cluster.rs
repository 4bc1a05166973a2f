//! Euclidean clustering (connected components under a distance threshold) with a kd-tree.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

/// Groups points whose chains of neighbours are closer than `radius` metres. Returns the clusters as point
/// indices, largest first; clusters smaller than `min_points` are dropped.
pub fn euclidean_clusters(
    points: &[Point3<f64>],
    radius: f64,
    min_points: usize,
) -> Vec<Vec<usize>> {
    if points.is_empty() {
        return Vec::new();
    }
    let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&coords);
    let r2 = radius * radius;
    let mut label = vec![usize::MAX; points.len()];
    let mut clusters = Vec::new();
    for seed in 0..points.len() {
        if label[seed] != usize::MAX {
            continue;
        }
        let id = clusters.len();
        let mut members = vec![seed];
        label[seed] = id;
        let mut head = 0;
        while head < members.len() {
            let i = members[head];
            head += 1;
            for n in tree.within_unsorted::<SquaredEuclidean>(&coords[i], r2) {
                let j = n.item as usize;
                if label[j] == usize::MAX {
                    label[j] = id;
                    members.push(j);
                }
            }
        }
        clusters.push(members);
    }
    clusters.retain(|c| c.len() >= min_points);
    clusters.sort_by_key(|c| std::cmp::Reverse(c.len()));
    clusters
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separates_two_blobs() {
        let mut pts = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                pts.push(Point3::new(i as f64 * 0.005, j as f64 * 0.005, 0.0));
                pts.push(Point3::new(1.0 + i as f64 * 0.005, j as f64 * 0.005, 0.0));
            }
        }
        pts.push(Point3::new(5.0, 5.0, 5.0));
        let c = euclidean_clusters(&pts, 0.008, 5);
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].len(), 100);
        assert_eq!(c[1].len(), 100);
    }
}
