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

/// A frequency in `width` characters with `decimals` decimals, or in scientific notation
/// where those decimals would show a non-zero frequency as zero (a speed of 1e-300 rpm read
/// 0.0000 Hz everywhere).
fn hz(value: f64, width: usize, decimals: usize) -> String {
    if value != 0.0 && value.abs() < 0.5 * 10f64.powi(-(decimals as i32)) {
        format!("{value:>width$.3e}")
    } else {
        format!("{value:>width$.decimals$}")
    }
}

fn print_table(g: &Gearbox, k: &Kinematics, t: &Templates, format: OutputFormat) {
    if format == OutputFormat::Csv {
        println!("hypothesis,hz,order,weight,harmonic,comb");
        let row = |name: &str, tpl: &Template, comb: &[epicycle::method::model::Line]| {
            let peak = tpl.max_magnitude();
            for l in &tpl.lines {
                println!(
                    "{name},{},{:.6},{:.5},{},{}",
                    hz(l.order * k.carrier_hz, 0, 4),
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
    println!("carrier fc            {} Hz", hz(k.carrier_hz, 10, 4));
    println!("mesh fm = Na·fc       {} Hz", hz(k.mesh_hz, 10, 4));
    println!(
        "sun fs (absolute)     {} Hz   ratio fs/fc = {:.4}",
        hz(k.sun_hz, 10, 4),
        k.ratio
    );
    println!(
        "sun rel. carrier fsc  {} Hz   (sun fault)",
        hz(k.sun_rel_hz, 10, 4)
    );
    println!(
        "planet rel. fpc       {} Hz   (planet fault)",
        hz(k.planet_rel_hz, 10, 4)
    );
    println!("planet fp (absolute)  {} Hz", hz(k.planet_hz, 10, 4));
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
                "    {mark} {} Hz  order {:>9.4}  weight {:.3}",
                hz(l.order * k.carrier_hz, 10, 3),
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

#[cfg(test)]
mod tests {
    use super::hz;

    #[test]
    fn frequencies_too_small_for_their_decimals_read_in_scientific_notation() {
        assert_eq!(hz(15.216_666, 10, 4), "   15.2167");
        assert_eq!(hz(0.0, 10, 4), "    0.0000");
        assert_eq!(hz(0.000_06, 10, 4), "    0.0001");
        assert_eq!(hz(1.521_666_7e-301, 10, 4), "1.522e-301");
        assert_eq!(hz(1.5e-5, 12, 4), "    1.500e-5");
        assert_eq!(hz(-4e-7, 0, 4), "-4.000e-7");
    }
}
