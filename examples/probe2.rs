use epicycle::geometry::*;
use epicycle::plan::*;
fn main() {
    let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
    let plan = Plan::new(g, DiagnosisConfig::default(), 913.0, 12000.0/32768.0).unwrap();
    for o in [280.5714f64, 214.857, 81.714] {
        for f in 0..3 {
            let near: Vec<String> = plan.templates.reach[f].iter().filter(|x| (*x - o).abs() < 0.3).map(|x| format!("{x:.4}")).collect();
            println!("{o} fault {f} reach near: {near:?}");
        }
    }
    println!("reach sizes {:?}", plan.templates.reach.iter().map(|r| r.len()).collect::<Vec<_>>());
    let p3: Vec<String> = plan.templates.reach[2].iter().filter(|x| **x > 270.0 && **x < 290.0).map(|x| format!("{x:.3}")).collect();
    println!("{p3:?}");
}
