//! Writes the pictures in `docs/`: a gallery of procedural shapes per category and frames of the shipped
//! sample sequence (color | depth | instance masks).
//! `cargo run --release --example docs_pictures`
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use sdfest::geometry::PinholeCamera;
use sdfest::io::{ReadOptions, Sequence};
use sdfest::synth::ShapeFamily;
use sdfest::synth::raycast::RayScene;

const CELL: u32 = 160;

fn look_at_y_up(eye: Point3<f64>, target: Point3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&Vector3::y()).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn colormap(t: f64) -> [u8; 3] {
    // A simple blue-green-yellow ramp.
    let t = t.clamp(0.0, 1.0);
    [
        (255.0 * t.powf(1.5)) as u8,
        (255.0 * (0.2 + 0.7 * t)) as u8,
        (255.0 * (0.6 * (1.0 - t) + 0.1)) as u8,
    ]
}

fn label_color(l: u16) -> [u8; 3] {
    if l == 0 {
        return [0, 0, 0];
    }
    let palette = [
        [230, 25, 75],
        [60, 180, 75],
        [255, 225, 25],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
    ];
    palette[(l as usize - 1) % palette.len()]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // 1. Shape gallery: one row per category, five instances each.
    let cols = 5u32;
    let mut gallery =
        image::RgbImage::from_pixel(CELL * cols, CELL * 6, image::Rgb([255, 255, 255]));
    let cam = PinholeCamera::new(
        CELL,
        CELL,
        200.0,
        200.0,
        CELL as f64 / 2.0 - 0.5,
        CELL as f64 / 2.0 - 0.5,
    );
    for (row, family) in ShapeFamily::ALL.iter().enumerate() {
        for col in 0..cols {
            let mesh = sdfest::synth::dataset::procedural_shape(*family, 0, col as u64);
            let (lo, hi) = mesh.bounds().ok_or("empty mesh")?;
            let size = (hi - lo).norm();
            let mut scene = RayScene::new();
            scene.add(&mesh, 1, [0.8, 0.5, 0.3])?;
            let d = 1.35 * size;
            let eye = Point3::new(0.55 * d, 0.45 * d, 0.7 * d);
            let pose = look_at_y_up(eye, Point3::origin());
            let hits = scene.render(&cam, &pose);
            let light = (pose.rotation * Vector3::new(0.3, -0.5, -1.0)).normalize();
            for (i, h) in hits.iter().enumerate() {
                if let Some(h) = h {
                    let s = 0.25 + 0.75 * h.normal.dot(&light).max(0.0);
                    let c = [(200.0 * s) as u8, (140.0 * s) as u8, (90.0 * s) as u8];
                    gallery.put_pixel(
                        col * CELL + i as u32 % CELL,
                        row as u32 * CELL + i as u32 / CELL,
                        image::Rgb(c),
                    );
                }
            }
        }
    }
    gallery.save("docs/shapes.png")?;

    // 2. Frames of the shipped sample: color | depth | masks.
    let seq = Sequence::open("sequences/tabletop", &ReadOptions::default())?;
    let picks = [0usize, seq.len() / 2];
    let f0 = seq.frame(0)?;
    let (w, h) = (f0.depth.width, f0.depth.height);
    let mut out = image::RgbImage::new(3 * w, h * picks.len() as u32);
    for (r, &k) in picks.iter().enumerate() {
        let f = seq.frame(k)?;
        let (lo, hi) = f.depth.range().ok_or("no depth")?;
        let masks = f.masks.as_ref().ok_or("no masks")?;
        for v in 0..h {
            for u in 0..w {
                let y = r as u32 * h + v;
                if let Some(c) = &f.color {
                    out.put_pixel(u, y, image::Rgb(c.get(u, v)));
                }
                let d = f.depth.get(u, v);
                let dc = if d > 0.0 {
                    colormap(((d - lo) / (hi - lo)) as f64)
                } else {
                    [0, 0, 0]
                };
                out.put_pixel(w + u, y, image::Rgb(dc));
                out.put_pixel(
                    2 * w + u,
                    y,
                    image::Rgb(label_color(masks.labels.get(u, v))),
                );
            }
        }
    }
    out.save("docs/synth_frames.png")?;
    println!("wrote docs/shapes.png and docs/synth_frames.png");
    let _ = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    Ok(())
}
