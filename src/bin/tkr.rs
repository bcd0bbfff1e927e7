//! The `tkr` command line: orchestration only; all physics is in the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use tkr::contact::press::{press, press_free_vv};
use tkr::error::Result;
use tkr::model::implant::{list_implants, resolve_implant, Implant};
use tkr::report;

/// Simulator of total-knee-replacement bench tests.
#[derive(Parser)]
#[command(name = "tkr", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Press the femoral component onto the insert at a flexion angle under an
    /// axial load; print the per-region contact and write a pressure map.
    Contact {
        /// Implant model name (see `tkr implant list`) or path to a .toml file.
        #[arg(long, default_value = "ps_medium")]
        implant: String,
        /// Flexion angle, degrees.
        #[arg(long, default_value_t = 0.0)]
        flexion: f64,
        /// Axial compressive load, newtons.
        #[arg(long, default_value_t = 700.0)]
        load: f64,
        /// Also let the femur settle in varus-valgus (two-DOF seat).
        #[arg(long)]
        free_vv: bool,
        /// Output folder.
        #[arg(long, default_value = "results/contact")]
        out: PathBuf,
    },
    /// Implant models: list them or export their meshes.
    Implant {
        #[command(subcommand)]
        action: ImplantAction,
    },
}

#[derive(Subcommand)]
enum ImplantAction {
    /// List the built-in implant models.
    List,
    /// Write the implant's meshes (in the tkr implant frame, metres) as STL.
    Export {
        /// Implant model name or path to a .toml file.
        model: String,
        /// Output folder.
        #[arg(long, default_value = "results/implant")]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Contact {
            implant,
            flexion,
            load,
            free_vv,
            out,
        } => contact(&implant, flexion, load, free_vv, &out),
        Command::Implant {
            action: ImplantAction::List,
        } => {
            for name in list_implants() {
                println!("{name}");
            }
            Ok(())
        }
        Command::Implant {
            action: ImplantAction::Export { model, out },
        } => export(&model, &out),
    }
}

fn load(name: &str) -> Result<Implant> {
    let path = resolve_implant(name)?;
    eprintln!("loading {} ...", path.display());
    Implant::load(&path)
}

fn contact(
    name: &str,
    flexion_deg: f64,
    load_n: f64,
    free_vv: bool,
    out: &std::path::Path,
) -> Result<()> {
    let implant = load(name)?;
    let pair = &implant.tibiofemoral;
    eprintln!(
        "{}: {} springs on the insert, femoral mesh {} triangles; seating at {flexion_deg} deg under {load_n} N ...",
        implant.name,
        pair.layer().len(),
        implant.femoral.mesh.num_triangles()
    );
    let seated = if free_vv {
        let (s, vv) = press_free_vv(
            pair,
            &implant.flexion_axis,
            flexion_deg.to_radians(),
            load_n,
        )?;
        println!("varus-valgus settled at {:.3} deg", vv.to_degrees());
        s
    } else {
        press(
            pair,
            &implant.flexion_axis,
            flexion_deg.to_radians(),
            load_n,
        )?
    };
    let c = &seated.contact;
    println!(
        "{} at {flexion_deg} deg flexion, {load_n} N axial: femur SI offset {:.4} mm, {} springs engaged ({} iterations)",
        implant.name,
        seated.y * 1e3,
        c.engaged,
        seated.iterations
    );
    print!("{}", report::region_table(c));
    println!(
        "net force on the femur [N]: ({:.3}, {:.3}, {:.3}); moment about its origin [N m]: ({:.4}, {:.4}, {:.4})",
        c.force_on_target.x,
        c.force_on_target.y,
        c.force_on_target.z,
        c.moment_on_target.x,
        c.moment_on_target.y,
        c.moment_on_target.z
    );
    let title = format!(
        "{}: contact pressure at {flexion_deg} deg flexion, {load_n} N",
        implant.name
    );
    let csv = report::write_text(out, "contact_regions.csv", &report::region_csv(c))?;
    let svg = report::write_text(
        out,
        "pressure_map.svg",
        &report::pressure_map_svg(pair.layer(), c, &title),
    )?;
    println!("wrote {} and {}", csv.display(), svg.display());
    Ok(())
}

fn export(name: &str, out: &std::path::Path) -> Result<()> {
    let implant = load(name)?;
    std::fs::create_dir_all(out).map_err(|e| tkr::error::Error::io(out, e))?;
    let mut parts = vec![("femoral", &implant.femoral), ("insert", &implant.insert)];
    if let Some(p) = &implant.patella {
        parts.push(("patella", p));
    }
    for (what, comp) in parts {
        let path = out.join(format!("{}_{what}.stl", implant.name));
        tkr::geometry::stl::write_stl(&path, &comp.mesh)?;
        for (r, region) in comp.regions.names().iter().enumerate() {
            let faces = comp.regions.faces(r);
            let sub = comp.mesh.subset(&faces, format!("{what}/{region}"))?;
            let rp = out.join(format!("{}_{what}_{region}.stl", implant.name));
            tkr::geometry::stl::write_stl(&rp, &sub)?;
        }
        println!(
            "wrote {} ({} triangles, regions {:?})",
            path.display(),
            comp.mesh.num_triangles(),
            comp.regions.names()
        );
    }
    Ok(())
}
