//! `p2net info`: what a dataset holds, and what is inconsistent in it, and
//! how its scans compare with real KITTI frames (class shares, points per
//! frame, range and remission deciles beside `p2net_kitti::REAL_KITTI`).

use std::path::PathBuf;

use anyhow::Result;
use p2net_kitti::{
    Dataset, LabelConfig, REAL_KITTI, SequenceInfo, StatsSummary, dataset_stats, inspect_sequence,
    label_totals, parse_sequence_list,
};

use crate::common::ConfigArg;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (DATASET/sequences/XX/...)
    #[arg(long, value_name = "DIR", required_unless_present_any = ["cpu", "gpu"])]
    dataset: Option<PathBuf>,
    /// Print the CPU tier the kernels run (scalar, neon, avx2, avx512, amx;
    /// `P2NET_CPU` to pick a lower one) and the CPU's features
    #[arg(long)]
    cpu: bool,
    /// List the GPU adapters burn's wgpu backend sees (a build with --features
    /// p2net-models/gpu); an error when there is none
    #[arg(long)]
    gpu: bool,
    /// Only these sequences, e.g. 00-03,08 [default: all]
    #[arg(long, value_name = "LIST")]
    sequences: Option<String>,
    #[command(flatten)]
    config: ConfigArg,
    /// Print JSON instead of text
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    if args.cpu {
        let tiers: Vec<&str> = p2net_cpu::CpuTier::available()
            .iter()
            .map(|t| t.name())
            .collect();
        println!("{}", p2net_cpu::describe());
        println!("tiers this CPU runs: {}", tiers.join(", "));
        p2net_cpu::selected()?;
        let (int8, bf16) = (
            p2net_models::Kernel::best(p2net_models::Reduced::Int8),
            p2net_models::Kernel::best(p2net_models::Reduced::Bf16),
        );
        println!(
            "kernels: int8 {}, bf16 {}",
            int8.describe(),
            if bf16 == p2net_models::Kernel::Amx {
                "AMX".to_string()
            } else {
                format!("{} (in float32: no bf16 hardware)", bf16.name())
            }
        );
    }
    if args.gpu {
        for (i, name) in p2net_models::wgpu_adapters()?.iter().enumerate() {
            println!("wgpu adapter {i}: {name}");
        }
    }
    let Some(dataset) = &args.dataset else {
        return Ok(());
    };
    let config = args.config.load()?;
    let ds = Dataset::open(dataset)?;
    let ids = match &args.sequences {
        Some(spec) => parse_sequence_list(spec)?,
        None => ds.sequence_ids()?,
    };
    if ids.is_empty() {
        anyhow::bail!("{}: no sequences", ds.sequences_dir().display());
    }
    let infos: Vec<SequenceInfo> = ids
        .iter()
        .map(|id| inspect_sequence(&ds, id, &config))
        .collect();
    let problems: usize = infos.iter().map(|i| i.problems.len()).sum();
    let stats = dataset_stats(&infos, &config);
    if args.json {
        let names: Vec<String> = (0..config.num_classes())
            .map(|c| config.class_name(c))
            .collect();
        let out = serde_json::json!({
            "dataset": ds.root,
            "classes": names,
            "sequences": infos,
            "problems": problems,
            "scan_statistics": stats,
            "real_kitti": REAL_KITTI,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print_text(&ds, &infos, &config);
        print_beside_real_kitti(&stats);
    }
    if problems > 0 {
        anyhow::bail!("{problems} problem(s) found in {}", ds.root.display());
    }
    Ok(())
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "no" }
}

fn print_text(ds: &Dataset, infos: &[SequenceInfo], config: &LabelConfig) {
    println!("dataset {}", ds.root.display());
    println!("| seq | frames | points min | median | max | labels | poses | calib | times |");
    println!("|-----|-------:|-----------:|-------:|----:|:------:|:-----:|:-----:|:-----:|");
    for i in infos {
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            i.id,
            i.frames,
            i.points_min,
            i.points_median,
            i.points_max,
            yes(i.labels),
            yes(i.poses),
            yes(i.calib),
            yes(i.times)
        );
    }
    let total = label_totals(infos, config.num_classes());
    let all: u64 = total.iter().sum();
    if all > 0 {
        println!(
            "\nground truth by class (all sequences; real KITTI: {}):",
            REAL_KITTI.class_source
        );
        for (c, n) in total.iter().enumerate() {
            let tag = if config.is_ignored(c) {
                " (ignored)"
            } else {
                ""
            };
            let name = config.class_name(c);
            println!(
                "  {:>2} {:<15} {:>10} {:6.2} %   real KITTI {:5.2} %{tag}",
                c,
                name,
                n,
                100.0 * *n as f64 / all as f64,
                REAL_KITTI.class_percent(&name)
            );
        }
    }
    for i in infos {
        for p in &i.problems {
            println!("problem in sequence {}: {p}", i.id);
        }
    }
}

fn deciles(v: &[f64; 9], digits: usize) -> String {
    v.iter()
        .map(|x| format!("{x:.digits$}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Points per frame, ranges and remissions beside real KITTI's.
fn print_beside_real_kitti(s: &StatsSummary) {
    if s.frames == 0 {
        return;
    }
    let r = &REAL_KITTI;
    println!(
        "\nscans beside real KITTI ({} scans read; real: {}):",
        s.frames, r.source
    );
    println!("| | this dataset | real KITTI |");
    println!("|---|---|---|");
    println!(
        "| points per frame | {:.0} | {:.0} |",
        s.points_per_frame, r.points_per_frame
    );
    println!(
        "| range deciles, m | {} | {} |",
        deciles(&s.range_deciles_m, 1),
        deciles(&r.range_deciles_m, 1)
    );
    println!(
        "| points within 5 m | {:.1} % | {:.1} % |",
        s.within_5m_percent, r.within_5m_percent
    );
    println!(
        "| remission deciles | {} | {} |",
        deciles(&s.remission_deciles, 2),
        deciles(&r.remission_deciles, 2)
    );
    println!(
        "| remission 0 | {:.1} % | {:.1} % |",
        s.zero_remission_percent, r.zero_remission_percent
    );
}
