//! `epicycle model`: kinematics and templates of a gear set.

use anyhow::{anyhow, Result};
use clap::Args;

use super::{GearboxArgs, Outcome, OutputFormat};
use epicycle::method::geometry::{Fault, Gearbox, Kinematics};
use epicycle::method::model::{Template, Templates};

#[derive(Args, Debug)]
pub struct ModelArgs {
    #[command(flatten)]
    pub gearbox: GearboxArgs,
    /// Input (carrier) speed in rpm.
    #[arg(long)]
    pub input_rpm: f64,
    /// Mesh harmonics to evaluate, comma-separated [default: 1,2,3].
    #[arg(long, value_delimiter = ',')]
    pub harmonics: Option<Vec<u32>>,
    #[arg(long, value_enum, default_value = "table")]
    pub format: OutputFormat,
}

pub fn run(args: ModelArgs) -> Result<Outcome> {
    let (spec, mut config) = args.gearbox.resolve()?;
    // The file's `[simulation]` section too: a misspelt key there is refused here as by
    // `simulate`, not only when the file is first simulated from.
    if let Some(path) = &args.gearbox.gearbox {
        epicycle::simulate::parameters::load_simulation_file(path)?;
    }
    let spec = spec.ok_or_else(|| {
        anyhow!("no gear set: give --ring, --sun, --planet and --planets, or --gearbox FILE.toml")
    })?;
    if let Some(mut h) = args.harmonics {
        // As `diagnose --harmonics` takes them: ascending, each once.
        h.sort_unstable();
        h.dedup();
        config.model.mesh_harmonics = h;
    }
    let gearbox = Gearbox::new(spec)?;
    for w in gearbox.warnings() {
        eprintln!("epicycle: warning: {w}");
    }
    let k = gearbox.kinematics(args.input_rpm)?;
    let templates = Templates::new(&gearbox, &config.model)?;
    match args.format {
        OutputFormat::Json => println!(
            "{}",
            serde_json::to_string_pretty(&epicycle::fleet::report::model_json(&k, &templates))?
        ),
        OutputFormat::Table | OutputFormat::Csv => {
            print_table(&gearbox, &k, &templates, args.format)
        }
    }
    Ok(Outcome::Clean)
}

fn print_table(g: &Gearbox, k: &Kinematics, t: &Templates, format: OutputFormat) {
    if format == OutputFormat::Csv {
        println!("hypothesis,hz,order,weight,harmonic,comb");
        let row = |name: &str, tpl: &Template, comb: &[epicycle::method::model::Line]| {
            let peak = tpl.max_magnitude();
            for l in &tpl.lines {
                println!(
                    "{name},{:.4},{:.6},{:.5},{},{}",
                    l.order * k.carrier_hz,
                    l.order,
                    l.magnitude() / peak,
                    l.harmonic,
                    comb.iter().any(|c| c.key == l.key)
                );
            }
        };
        row("healthy", &t.healthy, &[]);
        for f in Fault::ALL {
            row(f.name(), t.fault(f), t.candidates(f));
        }
        return;
    }
    let s = g.spec();
    println!(
        "gear set: Na={} Ns={} Np={} P={} ({})",
        s.ring_teeth,
        s.sun_teeth,
        s.planet_teeth,
        s.planets,
        if g.equally_spaced() {
            "equally spaced"
        } else {
            "planet angles given"
        }
    );
    println!("carrier fc            {:>10.4} Hz", k.carrier_hz);
    println!("mesh fm = Na·fc       {:>10.4} Hz", k.mesh_hz);
    println!(
        "sun fs (absolute)     {:>10.4} Hz   ratio fs/fc = {:.4}",
        k.sun_hz, k.ratio
    );
    println!(
        "sun rel. carrier fsc  {:>10.4} Hz   (sun fault)",
        k.sun_rel_hz
    );
    println!(
        "planet rel. fpc       {:>10.4} Hz   (planet fault)",
        k.planet_rel_hz
    );
    println!("planet fp (absolute)  {:>10.4} Hz", k.planet_hz);
    println!();
    println!(
        "template lines (weight = predicted magnitude / largest; * = comb line, differs from healthy):"
    );
    let show = |name: &str, tpl: &Template, comb: &[epicycle::method::model::Line]| {
        let peak = tpl.max_magnitude();
        println!(
            "  {name} ({} lines, {} in comb)",
            tpl.lines.len(),
            comb.len()
        );
        for l in tpl.lines.iter().filter(|l| l.harmonic == 1) {
            let mark = if comb.iter().any(|c| c.key == l.key) {
                "*"
            } else {
                " "
            };
            println!(
                "    {mark} {:>10.3} Hz  order {:>9.4}  weight {:.3}",
                l.order * k.carrier_hz,
                l.order,
                l.magnitude() / peak
            );
        }
    };
    println!("  (lines around the first mesh harmonic; --format json or csv lists all)");
    show("healthy", &t.healthy, &[]);
    for f in Fault::ALL {
        show(f.name(), t.fault(f), t.candidates(f));
    }
}
