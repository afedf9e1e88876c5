//! Times the batched labels on 256 side grasps with offsets and tilts
//! (CPU-time friendly: run under `perf stat` for cycles).
//!
//! `cargo run --release -p wrench --example time_labels`

use wrench::{GripperConfig, evaluate_batch};

fn main() -> Result<(), wrench::Error> {
    let g = GripperConfig::load(GripperConfig::repository_default_path())?;
    let e: [f64; 3] = [0.03, 0.02, 0.05];
    let x = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, e[0].ln(), e[1].ln(), e[2].ln(), 0.5f64.ln(), 0.3f64.ln(), 0.0, 0.0, 0.0];
    let mut a = Vec::new();
    for i in 0..256 {
        let u = (i as f64 * 0.618_033_988_75).fract() - 0.5;
        let v = (i as f64 * 0.754_877_666_25).fract() - 0.5;
        let w = (i as f64 * 0.569_840_290_99).fract() - 0.5;
        a.extend_from_slice(&[0.0, 0.02 * u, 0.06 * v, -std::f64::consts::FRAC_PI_2, 0.3 * w, 0.0, 0.075]);
    }
    let reps = 400;
    let t = std::time::Instant::now();
    let mut n = 0;
    for _ in 0..reps {
        n += evaluate_batch(&x, &a, 256, &g)?.len();
    }
    println!("{:.3} us/grasp (wall) over {n} grasps", t.elapsed().as_secs_f64() * 1e6 / n as f64);
    Ok(())
}
