use super::*;
use crate::spectrum::SpectrumAnalyzer;

fn short(fault: Option<LocalFault>, seconds: f64) -> SimConfig {
    SimConfig {
        fault,
        duration_s: seconds,
        settle_s: 0.1,
        rtol: 1e-4,
        ..SimConfig::paper()
    }
}

#[test]
fn quick_look() {
    for torque in [100.0, 500.0] {
        let mut base = short(None, 2.0);
        base.parameters.output_torque_nm = torque;
        let h = simulate_clean(&base, 0.0).unwrap();
        for loc in [Fault::Sun, Fault::Ring, Fault::Planet] {
            let f = simulate_clean(
                &SimConfig {
                    fault: Some(LocalFault {
                        location: loc,
                        stiffness_loss: 0.35,
                        planet: 0,
                    }),
                    ..base.clone()
                },
                0.0,
            )
            .unwrap();
            let n = h.clean.len();
            let an = SpectrumAnalyzer::new(n, 20000.0);
            let sh = an.analyze(&h.clean, n / 2);
            let sf = an.analyze(&f.clean, n / 2);
            let mut d: Vec<(usize, f64, f64)> = (((70.0 * 15.2) / sh.df) as usize
                ..((330.0 * 15.2) / sh.df) as usize)
                .map(|i| (i, sf.magnitude[i], sh.magnitude[i]))
                .collect();
            d.sort_by(|a, b| (b.1 - b.2).abs().total_cmp(&(a.1 - a.2).abs()));
            let pw = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64;
            eprintln!(
                "{torque} {loc}: power h {:.3e} f {:.3e} noise10s {:.3}",
                pw(&h.clean),
                pw(&f.clean),
                (pw(&h.clean) / 10.0 * 6.0 / 200000.0).sqrt()
            );
            for (b, a, c) in d.iter().take(6) {
                eprintln!(
                    "  {:.1} Hz (order {:.3}) faulty {:.3e} healthy {:.3e}",
                    *b as f64 * sh.df,
                    *b as f64 * sh.df / (913.0 / 60.0),
                    a,
                    c
                );
            }
        }
    }
}
