//! Runs the embedded detector (support plane + clusters) on one frame of a sequence and writes an overlay:
//! `cargo run --release --example detect -- PATH [FRAME] [OUT.png]`
use sdfest::io::{ReadOptions, Sequence};
use sdfest::segment::{DetectorSettings, detect_on_support};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).ok_or("usage: detect PATH [FRAME] [OUT.png]")?;
    let k: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let out = args
        .get(3)
        .cloned()
        .unwrap_or_else(|| "outputs/detect.png".into());
    let seq = Sequence::open(path, &ReadOptions::default())?;
    let frame = seq.frame(k)?;
    let t = std::time::Instant::now();
    let det = detect_on_support(&frame, &DetectorSettings::default())?;
    println!(
        "{} detections in {:.1} ms, plane {:?}",
        det.detections.len(),
        t.elapsed().as_secs_f64() * 1e3,
        det.support_plane
    );
    for d in &det.detections {
        println!("  label {}: {} px", d.label, d.pixels);
    }
    let palette = [
        [230u8, 25, 75],
        [60, 180, 75],
        [255, 225, 25],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
    ];
    let (w, h) = (frame.depth.width, frame.depth.height);
    let mut img = image::RgbImage::new(w, h);
    for v in 0..h {
        for u in 0..w {
            let base = frame.color.as_ref().map_or([90, 90, 90], |c| c.get(u, v));
            let l = det.labels.get(u, v);
            let px = if l == 0 {
                base
            } else {
                let c = palette[(l as usize - 1) % palette.len()];
                [0, 1, 2].map(|i| ((base[i] as u16 + c[i] as u16) / 2) as u8)
            };
            img.put_pixel(u, v, image::Rgb(px));
        }
    }
    img.save(&out)?;
    println!("wrote {out}");
    Ok(())
}
