use epicycle::geometry::*;
use epicycle::model::*;
fn main() {
    let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
    for w in [60.0, 90.0, 120.0, 180.0] {
        let mut c = ModelConfig::default();
        c.window.width_deg = w;
        let t = Templates::new(&g, &c).unwrap();
        let h1: Vec<String> = t.healthy.lines.iter().filter(|l| l.harmonic==1).map(|l| format!("{}:{:.3}", l.order, l.magnitude())).collect();
        let r1: Vec<String> = t.faults[0].lines.iter().filter(|l| l.harmonic==1).map(|l| format!("{}:{:.3}", l.order, l.magnitude())).collect();
        println!("w={w} healthy {} ring {} sun {} planet {} cand {:?}", t.healthy.lines.len(), t.faults[0].lines.len(), t.faults[1].lines.len(), t.faults[2].lines.len(), t.candidates.iter().map(|c| c.len()).collect::<Vec<_>>());
        println!("  H {}\n  R {}", h1.join(" "), r1.join(" "));
    }
}
