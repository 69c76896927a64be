use epicycle::backend::{cpu::CpuBackend, Backend};
use epicycle::geometry::*;
use epicycle::indicator::*;
use epicycle::pipeline::prepare;
use epicycle::plan::*;
use epicycle::spectrum::SpectrumAnalyzer;
use epicycle::synth::*;
fn main() {
    let mut cfg = FleetConfig::default();
    if let Ok(s) = std::env::var("SNR") { cfg.sensor.snr_db = s.parse().unwrap(); }
    if let Ok(s) = std::env::var("N") { cfg.sensor.n_samples = s.parse().unwrap(); }
    cfg.healthy_records = 6;
    cfg.records_per_case = 2;
    let t0 = std::time::Instant::now();
    let fleet = cfg.generate().unwrap();
    eprintln!("synth {:?}", t0.elapsed());
    let df = cfg.sensor.sample_rate_hz / cfg.sensor.n_samples as f64;
    let plan = Plan::new(fleet.gearbox.clone(), DiagnosisConfig::default(), 913.0, df).unwrap();
    println!("lines ring {} sun {} planet {} dropped {:?}", plan.combs[0].lines.len(), plan.combs[1].lines.len(), plan.combs[2].lines.len(), plan.combs.iter().map(|c| c.dropped).collect::<Vec<_>>());
    let an = SpectrumAnalyzer::new(cfg.sensor.n_samples, cfg.sensor.sample_rate_hz);
    let be = CpuBackend;
    let prep = |r: &SynthRecord| prepare(&plan, &an, &r.signal, r.input_rpm).unwrap();
    let base: Vec<_> = fleet.baseline.iter().map(|r| prep(r).bands).collect();
    let bm = be.measure(&plan.config.comb, &base).unwrap();
    let refs: Vec<&[_]> = bm.iter().map(|m| m.as_slice()).collect();
    let baseline = combine_baseline(&refs);
    let present = |m: &[epicycle::comb::LineMeasure], r: std::ops::Range<usize>| m[r].iter().filter(|l| l.present()).count();
    let ranges = plan.fault_ranges();
    println!("baseline present ring {} sun {} planet {}", present(&baseline, ranges[0].clone()), present(&baseline, ranges[1].clone()), present(&baseline, ranges[2].clone()));
    for r in &fleet.test {
        let p = prep(r);
        let m = be.measure(&plan.config.comb, &[p.bands.clone()]).unwrap();
        let a = be.alr(&plan, &m, &baseline).unwrap()[0];
        let (loc, sev) = locate(&a, &plan.config.thresholds);
        if r.label.starts_with("planet") || r.label.starts_with("ring:large") {
            for i in ranges[1].clone() {
                if m[0][i].present() || baseline[i].present() {
                    let o = plan.lines().nth(i).unwrap().order;
                    println!("   sun line {:.4} (frac {:.4}) mag {:.4} base {:.4} hw {}", o, o - o.floor(), m[0][i].magnitude, baseline[i].magnitude, m[0][i].half_width);
                }
            }
        }
        println!("{:16} rpm err {:+.4}% -> {:8} {:10} ring {:.3}({}) sun {:.3}({}) planet {:.3}({})", r.label, (p.carrier_hz*60.0/r.true_rpm-1.0)*100.0, loc.name(), sev.name(), a[0].value, a[0].lines, a[1].value, a[1].lines, a[2].value, a[2].lines);
    }
}
#[allow(dead_code)]
fn unused() {}
