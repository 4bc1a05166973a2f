//! HEALPix pixelization of the sphere in NESTED ordering (Górski et al. 2005), the S² part of the SO(3) grid.
//!
//! `pix2ang` and `ang2pix` follow the algorithm of method §2 (the healpix_cxx / healpy `nest` scheme):
//! colatitude `θ ∈ [0, π]` from the north pole (+z), longitude `φ ∈ [0, 2π)`, both radians. Like healpy,
//! points within 0.01 rad of a pole use `sin θ` instead of `1 − |cos θ|` (which loses precision there).

use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Largest supported order (`nside = 2^order`): pixel indices `12·4^order` must fit 64 bits (healpix_cxx limit).
pub const MAX_ORDER: u32 = 29;

/// Ring index of the southernmost corner of each base face, in units of `nside` (healpix `jrll`).
const JRLL: [i64; 12] = [2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4];
/// Longitude index of each base face centre, in units of `nside/2`·π/4 (healpix `jpll`).
const JPLL: [i64; 12] = [1, 3, 5, 7, 0, 2, 4, 6, 1, 3, 5, 7];

/// |cos θ| above which a point lies in a polar cap.
const TWO_THIRDS: f64 = 2.0 / 3.0;
/// Distance from a pole (radians) within which `ang2pix` works from `sin θ` (healpy's threshold).
const POLE_SIN_THRESHOLD: f64 = 0.01;
/// `|cos θ|` above which `pix2ang` and `ang2pix` prefer `sin θ` (healpy's threshold).
const POLE_Z_THRESHOLD: f64 = 0.99;
/// Distance (per unit-vector component) below which two pixel corners are the same point.
const CORNER_TOLERANCE: f64 = 1e-9;

/// Errors of the HEALPix functions.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HealpixError {
    /// `nside` is not a power of two in `1..=2^MAX_ORDER`.
    #[error("HEALPix nside {nside} is not a power of two between 1 and 2^{MAX_ORDER}")]
    BadNside {
        /// The nside given.
        nside: u64,
    },
    /// A pixel index is not below `12·nside²`.
    #[error("HEALPix pixel {pix} is out of range for nside {nside} ({npix} pixels)")]
    PixelOutOfRange {
        /// The pixel given.
        pix: u64,
        /// The resolution.
        nside: u64,
        /// Number of pixels, `12·nside²`.
        npix: u64,
    },
}

/// A HEALPix NESTED pixelization of resolution `nside = 2^order`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HealpixNest {
    order: u32,
    nside: u64,
}

impl HealpixNest {
    /// The pixelization for `nside`, which must be a power of two up to `2^MAX_ORDER`.
    pub fn new(nside: u64) -> Result<Self, HealpixError> {
        if !nside.is_power_of_two() || nside.trailing_zeros() > MAX_ORDER {
            return Err(HealpixError::BadNside { nside });
        }
        Ok(Self {
            order: nside.trailing_zeros(),
            nside,
        })
    }

    /// The pixelization of order `order` (`nside = 2^order`).
    pub fn from_order(order: u32) -> Result<Self, HealpixError> {
        if order > MAX_ORDER {
            return Err(HealpixError::BadNside {
                nside: 1u64.checked_shl(order).unwrap_or(0),
            });
        }
        Ok(Self {
            order,
            nside: 1 << order,
        })
    }

    /// Pixels per side of a base face.
    pub fn nside(&self) -> u64 {
        self.nside
    }

    /// `log2(nside)`.
    pub fn order(&self) -> u32 {
        self.order
    }

    /// Number of pixels, `12·nside²`.
    pub fn npix(&self) -> u64 {
        12 * self.nside * self.nside
    }

    /// Centre `(θ, φ)` of pixel `pix` (radians; colatitude in `[0, π]`, longitude in `[0, 2π)`).
    pub fn pix2ang(&self, pix: u64) -> Result<(f64, f64), HealpixError> {
        if pix >= self.npix() {
            return Err(HealpixError::PixelOutOfRange {
                pix,
                nside: self.nside,
                npix: self.npix(),
            });
        }
        let n = self.nside as i64;
        // face < 12 because pix < 12·nside².
        let (face, ix, iy) = self.xyf(pix);
        let (ix, iy) = (ix as i64, iy as i64);

        let jr = JRLL[face] * n - ix - iy - 1;
        let three_n2 = 3.0 * (n * n) as f64;
        // (z, sin θ when near a pole, ring pixel count / 4, ring shift)
        let (z, sin_theta, nr, kshift) = if jr < n {
            let tmp = (jr * jr) as f64 / three_n2;
            (1.0 - tmp, polar_sin(tmp), jr, 0)
        } else if jr > 3 * n {
            let nr = 4 * n - jr;
            let tmp = (nr * nr) as f64 / three_n2;
            (tmp - 1.0, polar_sin(tmp), nr, 0)
        } else {
            (
                (2 * n - jr) as f64 * 2.0 / (3.0 * n as f64),
                None,
                n,
                (jr - n) & 1,
            )
        };
        let mut jp = (JPLL[face] * nr + ix - iy + 1 + kshift).div_euclid(2);
        if jp > 4 * n {
            jp -= 4 * n;
        }
        if jp < 1 {
            jp += 4 * n;
        }
        let theta = match sin_theta {
            Some(s) => s.atan2(z),
            None => z.acos(),
        };
        let phi = (jp as f64 - (kshift + 1) as f64 * 0.5) * (FRAC_PI_2 / nr as f64);
        Ok((theta, phi))
    }

    /// The pixel containing direction `(θ, φ)` (radians; any `φ`, wrapped here; `θ` is clamped to `[0, π]`).
    /// A non-finite angle gives an unspecified but valid pixel.
    pub fn ang2pix(&self, theta: f64, phi: f64) -> u64 {
        let theta = theta.clamp(0.0, PI);
        let near_pole = !(POLE_SIN_THRESHOLD..=PI - POLE_SIN_THRESHOLD).contains(&theta);
        let z = theta.cos();
        let za = z.abs();
        let n = self.nside as i64;
        let nf = self.nside as f64;
        let mut tt = phi.rem_euclid(TAU) / FRAC_PI_2;
        // rem_euclid may round up to the modulus itself; that longitude is 0.
        if !(0.0..4.0).contains(&tt) {
            tt = 0.0;
        }
        let (face, ix, iy) = if za <= TWO_THIRDS {
            let t1 = nf * (0.5 + tt);
            let t2 = 0.75 * nf * z;
            let jp = (t1 - t2) as i64; // index of the ascending edge line
            let jm = (t1 + t2) as i64; // index of the descending edge line
            let ifp = jp >> self.order;
            let ifm = jm >> self.order;
            let face = if ifp == ifm {
                (ifp & 3) + 4
            } else if ifp < ifm {
                ifp
            } else {
                ifm + 8
            };
            (face, jm & (n - 1), n - (jp & (n - 1)) - 1)
        } else {
            let ntt = (tt as i64).min(3);
            let tp = tt - ntt as f64;
            let tmp = if near_pole && za >= POLE_Z_THRESHOLD {
                nf * theta.sin() / ((1.0 + za) / 3.0).sqrt()
            } else {
                nf * (3.0 * (1.0 - za)).sqrt()
            };
            let jp = ((tp * tmp) as i64).min(n - 1);
            let jm = (((1.0 - tp) * tmp) as i64).min(n - 1);
            if z >= 0.0 {
                (ntt, n - jm - 1, n - jp - 1)
            } else {
                (ntt + 8, jp, jm)
            }
        };
        // Clamps keep a valid pixel for any float input (NaN casts to 0).
        let face = face.clamp(0, 11) as u64;
        let ix = ix.clamp(0, n - 1) as u64;
        let iy = iy.clamp(0, n - 1) as u64;
        face * self.nside * self.nside + spread_bits(ix) + (spread_bits(iy) << 1)
    }

    /// Face number and integer face coordinates `(face, ix, iy)` of pixel `pix` (`pix < npix`).
    fn xyf(&self, pix: u64) -> (usize, u64, u64) {
        let face_pixels = self.nside * self.nside;
        let in_face = pix % face_pixels;
        (
            (pix / face_pixels) as usize,
            compress_bits(in_face),
            compress_bits(in_face >> 1),
        )
    }

    /// The four corners of pixel `pix` as unit vectors (x, y, z with z toward θ = 0), in the order of the face
    /// coordinates (0,0), (1,0), (0,1), (1,1) from the pixel's (ix, iy) corner.
    pub fn corners(&self, pix: u64) -> Result<[[f64; 3]; 4], HealpixError> {
        if pix >= self.npix() {
            return Err(HealpixError::PixelOutOfRange {
                pix,
                nside: self.nside,
                npix: self.npix(),
            });
        }
        let (face, ix, iy) = self.xyf(pix);
        let n = self.nside as f64;
        let corner =
            |dx: u64, dy: u64| face_point(face, (ix + dx) as f64 / n, (iy + dy) as f64 / n);
        Ok([corner(0, 0), corner(1, 0), corner(0, 1), corner(1, 1)])
    }

    /// For every pixel, the other pixels that share at least one corner with it (edge and corner neighbours,
    /// 8 for most pixels, 7 where only three base faces meet), ascending. Symmetric.
    pub fn adjacency(&self) -> Vec<Vec<u64>> {
        let npix = self.npix();
        let mut corners: Vec<([f64; 3], u64)> = Vec::with_capacity(4 * npix as usize);
        for pix in 0..npix {
            for c in self.corners(pix).unwrap_or_default() {
                corners.push((c, pix));
            }
        }
        // Shared corners are the same point computed on different faces: equal up to rounding. Sorting by x and
        // scanning a window of that tolerance finds every coincident pair.
        corners.sort_by(|a, b| a.0[0].total_cmp(&b.0[0]));
        let mut adjacency = vec![Vec::new(); npix as usize];
        for (a, (ca, pa)) in corners.iter().enumerate() {
            for (cb, pb) in &corners[a + 1..] {
                if cb[0] - ca[0] > CORNER_TOLERANCE {
                    break;
                }
                let close = (ca[1] - cb[1]).abs() <= CORNER_TOLERANCE
                    && (ca[2] - cb[2]).abs() <= CORNER_TOLERANCE;
                if close && pa != pb {
                    adjacency[*pa as usize].push(*pb);
                    adjacency[*pb as usize].push(*pa);
                }
            }
        }
        for list in &mut adjacency {
            list.sort_unstable();
            list.dedup();
        }
        adjacency
    }
}

/// The point of base face `face` at continuous face coordinates `(x, y) ∈ [0, 1]²` as a unit vector
/// (healpix_cxx `xyf2loc`); the pixel `(ix, iy)` spans `[ix, ix+1]/nside × [iy, iy+1]/nside`.
fn face_point(face: usize, x: f64, y: f64) -> [f64; 3] {
    let jr = JRLL[face] as f64 - x - y;
    let (z, nr) = if jr < 1.0 {
        (1.0 - jr * jr / 3.0, jr)
    } else if jr > 3.0 {
        let nr = 4.0 - jr;
        (nr * nr / 3.0 - 1.0, nr)
    } else {
        ((2.0 - jr) * 2.0 / 3.0, 1.0)
    };
    let mut t = JPLL[face] as f64 * nr + x - y;
    if t < 0.0 {
        t += 8.0;
    }
    if t >= 8.0 {
        t -= 8.0;
    }
    let phi = if nr < 1e-15 {
        0.0
    } else {
        0.5 * FRAC_PI_2 * t / nr
    };
    let sin_theta = (1.0 - z * z).max(0.0).sqrt();
    [sin_theta * phi.cos(), sin_theta * phi.sin(), z]
}

/// Centre `(θ, φ)` (radians) of NESTED pixel `pix` at resolution `nside` (healpy `pix2ang(nside, pix,
/// nest=True)`).
pub fn pix2ang_nest(nside: u64, pix: u64) -> Result<(f64, f64), HealpixError> {
    HealpixNest::new(nside)?.pix2ang(pix)
}

/// NESTED pixel containing direction `(θ, φ)` (radians) at resolution `nside` (healpy `ang2pix(nside, θ, φ,
/// nest=True)`).
pub fn ang2pix_nest(nside: u64, theta: f64, phi: f64) -> Result<u64, HealpixError> {
    Ok(HealpixNest::new(nside)?.ang2pix(theta, phi))
}

/// `sin θ` from `tmp = 1 − |cos θ|`, only where the cap is close enough to the pole for `acos` to lose
/// precision (healpix_cxx does the same).
fn polar_sin(tmp: f64) -> Option<f64> {
    (1.0 - tmp > POLE_Z_THRESHOLD).then(|| (tmp * (2.0 - tmp)).sqrt())
}

/// Puts bit `b` of `v` (b < 32) at position `2b`.
fn spread_bits(v: u64) -> u64 {
    let mut x = v & 0xFFFF_FFFF;
    x = (x | (x << 16)) & 0x0000_FFFF_0000_FFFF;
    x = (x | (x << 8)) & 0x00FF_00FF_00FF_00FF;
    x = (x | (x << 4)) & 0x0F0F_0F0F_0F0F_0F0F;
    x = (x | (x << 2)) & 0x3333_3333_3333_3333;
    (x | (x << 1)) & 0x5555_5555_5555_5555
}

/// Keeps the even bits of `v`, packed: the inverse of [`spread_bits`].
fn compress_bits(v: u64) -> u64 {
    let mut x = v & 0x5555_5555_5555_5555;
    x = (x | (x >> 1)) & 0x3333_3333_3333_3333;
    x = (x | (x >> 2)) & 0x0F0F_0F0F_0F0F_0F0F;
    x = (x | (x >> 4)) & 0x00FF_00FF_00FF_00FF;
    x = (x | (x >> 8)) & 0x0000_FFFF_0000_FFFF;
    (x | (x >> 16)) & 0x0000_0000_FFFF_FFFF
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bit_helpers_invert() {
        for v in [0u64, 1, 2, 3, 5, 0x1234, 0x1FFF_FFFF, 0xFFFF_FFFF] {
            assert_eq!(compress_bits(spread_bits(v)), v);
        }
        assert_eq!(spread_bits(0b111), 0b10101);
    }

    #[test]
    fn rejects_bad_nside() {
        assert!(HealpixNest::new(3).is_err());
        assert!(HealpixNest::new(0).is_err());
        assert!(HealpixNest::new(1 << 30).is_err());
        assert!(HealpixNest::from_order(30).is_err());
        assert_eq!(HealpixNest::from_order(13).unwrap().nside(), 8192);
        let h = HealpixNest::new(2).unwrap();
        assert!(matches!(
            h.pix2ang(48),
            Err(HealpixError::PixelOutOfRange { npix: 48, .. })
        ));
    }

    #[test]
    fn nside1_base_pixels() {
        // The 12 base pixels: 4 north (z = 2/3), 4 equatorial (z = 0), 4 south (z = -2/3).
        let h = HealpixNest::new(1).unwrap();
        for face in 0..12u64 {
            let (theta, phi) = h.pix2ang(face).unwrap();
            let expected_z = [2.0 / 3.0, 0.0, -2.0 / 3.0][(face / 4) as usize];
            assert!((theta.cos() - expected_z).abs() < 1e-15, "face {face}");
            let offset = if face / 4 == 1 { 0.0 } else { 0.5 };
            assert!(
                (phi - ((face % 4) as f64 + offset) * FRAC_PI_2).abs() < 1e-15,
                "face {face}"
            );
            assert_eq!(h.ang2pix(theta, phi), face);
        }
    }

    #[test]
    fn poles_and_wrapping() {
        let h = HealpixNest::new(4).unwrap();
        assert_eq!(h.ang2pix(0.0, 0.0), 15); // last pixel of face 0 touches the north pole
        assert_eq!(h.ang2pix(PI, 0.0), 8 * 16); // first pixel of face 8 touches the south pole
        let (theta, phi) = h.pix2ang(77).unwrap();
        assert_eq!(h.ang2pix(theta, phi + TAU), 77);
        assert_eq!(h.ang2pix(theta, phi - 3.0 * TAU), 77);
        assert!(h.ang2pix(f64::NAN, f64::NAN) < h.npix());
        assert!(h.ang2pix(f64::INFINITY, -f64::INFINITY) < h.npix());
    }

    #[test]
    fn face_points_match_centres_and_pixels() {
        for nside in [1u64, 2, 4, 8] {
            let h = HealpixNest::new(nside).unwrap();
            let n = nside as f64;
            for pix in 0..h.npix() {
                let (face, ix, iy) = h.xyf(pix);
                let (theta, phi) = h.pix2ang(pix).unwrap();
                let c = face_point(face, (ix as f64 + 0.5) / n, (iy as f64 + 0.5) / n);
                let e = [
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                ];
                assert!(
                    (0..3).all(|a| (c[a] - e[a]).abs() < 1e-12),
                    "nside {nside} pix {pix}"
                );
                // Points just inside each corner belong to the pixel.
                for (dx, dy) in [(0.01, 0.01), (0.99, 0.01), (0.01, 0.99), (0.99, 0.99)] {
                    let p = face_point(face, (ix as f64 + dx) / n, (iy as f64 + dy) / n);
                    let t = p[2].clamp(-1.0, 1.0).acos();
                    assert_eq!(
                        h.ang2pix(t, p[1].atan2(p[0])),
                        pix,
                        "nside {nside} pix {pix} ({dx}, {dy})"
                    );
                }
            }
        }
    }

    #[test]
    fn adjacency_counts_and_symmetry() {
        for nside in [2u64, 4, 8, 16] {
            let h = HealpixNest::new(nside).unwrap();
            let adj = h.adjacency();
            let sevens = adj.iter().filter(|a| a.len() == 7).count();
            // Only the pixels at the 8 points where three base faces meet have 7 neighbours.
            assert_eq!(sevens, 24, "nside {nside}");
            assert!(
                adj.iter().all(|a| a.len() == 7 || a.len() == 8),
                "nside {nside}"
            );
            for (p, list) in adj.iter().enumerate() {
                for &q in list {
                    assert!(adj[q as usize].contains(&(p as u64)));
                }
            }
        }
        // Base faces: a north face touches the other three at the pole, two equatorial faces along edges and
        // the south face below it at one corner.
        let adj = HealpixNest::new(1).unwrap().adjacency();
        assert_eq!(adj[0], vec![1, 2, 3, 4, 5, 8]);
    }

    #[test]
    fn large_order_round_trip() {
        let h = HealpixNest::from_order(13).unwrap();
        let npix = h.npix();
        for pix in [0, 1, 12345, npix / 3, npix / 2 + 7, npix - 1] {
            let (theta, phi) = h.pix2ang(pix).unwrap();
            assert_eq!(h.ang2pix(theta, phi), pix, "pix {pix}");
        }
    }
}
