//! `p2net bag info | export | refine | import`: ROS 2 bags (MCAP). Flags
//! and printing only; the work is `p2net_bag`'s.

use std::path::PathBuf;

use anyhow::Result;
use indicatif::ProgressBar;
use p2net_bag::{
    BagInfo, ExportOptions, ImportOptions, PoseSource, RefineOptions, RewriteSummary, ScoreFields,
    ScoreSource,
};
use p2net_models::Which;
use p2net_refiner::{Method, Refiner, RefinerOptions};
use p2net_temporal::DEFAULT_PREV;

use crate::args;
use crate::common::{ConfigArg, progress};
use crate::refine::{FastArgs, RangenetArgs};

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: BagCommand,
}

#[derive(clap::Subcommand)]
enum BagCommand {
    /// Topics, message types, counts, time span; each PointCloud2 topic's fields and layout
    Info(InfoArgs),
    /// A PointCloud2 topic as a SemanticKITTI sequence (velodyne/, times.txt, poses.txt, calib.txt)
    Export(ExportArgs),
    /// Refine a PointCloud2 topic and write the bag again with the labels as a new topic
    Refine(RefineArgs),
    /// Write a predictions folder into the bag as a new topic of labelled clouds
    Import(ImportArgs),
}

#[derive(clap::Args)]
struct InfoArgs {
    /// The bag (.mcap)
    #[arg(value_name = "FILE.mcap")]
    bag: PathBuf,
    /// Print JSON
    #[arg(long)]
    json: bool,
}

/// `--poses` and `--fixed-frame`, shared by export and refine.
#[derive(clap::Args, Debug, Clone)]
struct PoseArgs {
    /// Where each cloud's pose comes from: tf (/tf and /tf_static at the cloud's stamp),
    /// odometry (LiDAR odometry over the clouds), or a SemanticKITTI poses.txt (line i for
    /// message i; a calib.txt beside it gives Tr)
    #[arg(long, value_name = "tf|odometry|FILE", default_value = "tf")]
    poses: String,
    /// tf: the fixed (world) frame [default: the root of the cloud frame's tf tree]
    #[arg(long, value_name = "FRAME")]
    fixed_frame: Option<String>,
}

impl PoseArgs {
    fn source(&self) -> Result<PoseSource> {
        let source = match self.poses.as_str() {
            "tf" => PoseSource::Tf {
                fixed_frame: self.fixed_frame.clone(),
            },
            "odometry" => PoseSource::Odometry,
            file => PoseSource::File(PathBuf::from(file)),
        };
        anyhow::ensure!(
            self.fixed_frame.is_none() || matches!(source, PoseSource::Tf { .. }),
            "--fixed-frame applies to --poses tf only"
        );
        Ok(source)
    }
}

#[derive(clap::Args)]
struct ExportArgs {
    /// The bag (.mcap)
    #[arg(long, value_name = "FILE.mcap")]
    bag: PathBuf,
    /// The sensor_msgs/msg/PointCloud2 topic
    #[arg(long, value_name = "TOPIC")]
    points: String,
    /// Dataset root: OUT/sequences/SEQUENCE/...
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[arg(long, value_name = "XX", default_value = "00")]
    sequence: String,
    #[command(flatten)]
    poses: PoseArgs,
    /// Print a JSON summary
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct RefineArgs {
    /// The input bag (.mcap)
    #[arg(long, value_name = "IN.mcap")]
    bag: PathBuf,
    /// The sensor_msgs/msg/PointCloud2 topic to refine
    #[arg(long, value_name = "TOPIC")]
    points: String,
    /// The output bag: every input message and the new topic
    #[arg(long, value_name = "OUT.mcap")]
    out: PathBuf,
    /// The new topic [default: TOPIC/refined]
    #[arg(long, value_name = "TOPIC")]
    out_topic: Option<String>,
    /// Score fields of the cloud: PREFIX* for one float field per class (PREFIX0..), or NAME for
    /// one field with count q
    #[arg(
        long,
        value_name = "PREFIX*|NAME",
        default_value = "prob_*",
        conflicts_with = "scores"
    )]
    score_fields: ScoreFields,
    /// Scores root in SemanticKITTI layout instead of fields:
    /// DIR/sequences/SEQUENCE/scores/NNNNNN.npy for message NNNNNN
    #[arg(long, value_name = "DIR")]
    scores: Option<PathBuf>,
    /// The sequence of --scores
    #[arg(long, value_name = "XX", default_value = "00", requires = "scores")]
    sequence: String,
    /// Run directory of `p2net train` (needed for --method p2net)
    #[arg(long, value_name = "RUN")]
    model: Option<PathBuf>,
    #[arg(long, default_value = "p2net", value_parser = args::method_parser())]
    method: Method,
    /// Which weights of the run
    #[arg(long, default_value = "best", value_parser = args::which)]
    weights: Which,
    /// Previous frames for temporal-vote and rangenet-knn-temporal (P²Net uses its model's K)
    #[arg(long, value_name = "K", default_value_t = DEFAULT_PREV, value_parser = args::prev_frames)]
    prev: usize,
    /// temporal-vote: neighbours farther than this (metres) are left out
    #[arg(long, value_name = "M", default_value_t = 0.5, value_parser = args::distance)]
    max_dist: f32,
    #[command(flatten)]
    fast: FastArgs,
    #[command(flatten)]
    rangenet: RangenetArgs,
    #[command(flatten)]
    poses: PoseArgs,
    #[command(flatten)]
    config: ConfigArg,
    /// Print a JSON summary
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct ImportArgs {
    /// The input bag (.mcap)
    #[arg(long, value_name = "IN.mcap")]
    bag: PathBuf,
    /// The sensor_msgs/msg/PointCloud2 topic the labels belong to
    #[arg(long, value_name = "TOPIC")]
    points: String,
    /// Predictions root: DIR/sequences/SEQUENCE/predictions/NNNNNN.label for message NNNNNN
    #[arg(long, value_name = "DIR")]
    predictions: PathBuf,
    #[arg(long, value_name = "XX", default_value = "00")]
    sequence: String,
    /// The output bag: every input message and the new topic
    #[arg(long, value_name = "OUT.mcap")]
    out: PathBuf,
    /// The new topic [default: TOPIC/refined]
    #[arg(long, value_name = "TOPIC")]
    out_topic: Option<String>,
    /// Print a JSON summary
    #[arg(long)]
    json: bool,
}

/// The CLI's progress bar behind the library's [`p2net_bag::Progress`].
struct Bar(ProgressBar);

impl Bar {
    fn new(what: &str) -> Bar {
        Bar(progress(0, what))
    }
}

impl p2net_bag::Progress for Bar {
    fn set_total(&mut self, clouds: u64) {
        self.0.set_length(clouds);
    }
    fn inc(&mut self, clouds: u64) {
        self.0.inc(clouds);
    }
    fn finish(&mut self) {
        self.0.finish_and_clear();
    }
}

pub fn run(args: Args) -> Result<()> {
    match args.command {
        BagCommand::Info(a) => info(a),
        BagCommand::Export(a) => export(a),
        BagCommand::Refine(a) => refine(a),
        BagCommand::Import(a) => import(a),
    }
}

fn info_json(info: &BagInfo) -> serde_json::Value {
    let topics: Vec<_> = info
        .topics
        .iter()
        .map(|t| {
            let cloud = t.cloud.as_ref().map(|c| {
                let fields: Vec<_> = c
                    .fields
                    .iter()
                    .map(|f| {
                        serde_json::json!({
                            "name": f.name, "datatype": f.datatype,
                            "offset": f.offset, "count": f.count,
                        })
                    })
                    .collect();
                serde_json::json!({
                    "fields": fields, "point_step": c.point_step, "height": c.height,
                    "width": c.width, "organized": c.organized, "dense": c.dense,
                    "big_endian": c.big_endian, "min_points": c.min_points,
                    "max_points": c.max_points,
                })
            });
            serde_json::json!({
                "topic": t.topic, "type": t.message_type, "encoding": t.message_encoding,
                "messages": t.messages, "first_ns": t.first_ns, "last_ns": t.last_ns,
                "cloud": cloud,
            })
        })
        .collect();
    serde_json::json!({
        "path": info.path.display().to_string(),
        "messages": info.messages,
        "start_ns": info.start_ns,
        "end_ns": info.end_ns,
        "truncated": info.truncated,
        "topics": topics,
        "tf_problem": info.tf_problem,
    })
}

fn info(a: InfoArgs) -> Result<()> {
    let info = p2net_bag::info(&a.bag)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&info_json(&info))?);
    } else {
        print!("{info}");
    }
    Ok(())
}

fn truncated_note(truncated: bool, bag: &std::path::Path) {
    if truncated {
        eprintln!(
            "warning: {} is truncated (it ends in the middle of a record): the clouds before the cut were used",
            bag.display()
        );
    }
}

fn export(a: ExportArgs) -> Result<()> {
    let options = ExportOptions {
        topic: a.points.clone(),
        out: a.out.clone(),
        sequence: a.sequence.clone(),
        poses: a.poses.source()?,
    };
    let s = p2net_bag::export(&a.bag, &options, &mut Bar::new("export"))?;
    truncated_note(s.truncated, &a.bag);
    if a.json {
        let v = serde_json::json!({
            "sequence_dir": s.sequence_dir.display().to_string(),
            "frames": s.frames, "points": s.points, "nan_points": s.nan_points,
            "truncated": s.truncated,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "exported {} clouds ({} points, {} NaN points left out) of {} -> {}",
            s.frames,
            s.points,
            s.nan_points,
            a.points,
            s.sequence_dir.display()
        );
    }
    Ok(())
}

fn print_rewrite(
    s: &RewriteSummary,
    bag: &std::path::Path,
    out: &std::path::Path,
    seconds: f64,
    json: bool,
) -> Result<()> {
    truncated_note(s.truncated, bag);
    if json {
        let v = serde_json::json!({
            "out": out.display().to_string(), "out_topic": s.out_topic, "frames": s.frames,
            "points": s.points, "nan_points": s.nan_points, "copied": s.copied,
            "truncated": s.truncated, "seconds": seconds,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {} labelled clouds ({} points, {} NaN points with label 0) on {} and {} input messages in {seconds:.1} s -> {}",
            s.frames,
            s.points,
            s.nan_points,
            s.out_topic,
            s.copied,
            out.display()
        );
    }
    Ok(())
}

fn refine(a: RefineArgs) -> Result<()> {
    let rangenet = a
        .rangenet
        .params(if a.method == Method::RangenetKnnTemporal {
            a.prev
        } else {
            0
        });
    if a.method == Method::P2net && a.model.is_none() {
        anyhow::bail!("--method p2net needs --model RUN (a `p2net train` run directory)");
    }
    anyhow::ensure!(
        a.method == Method::P2net || a.fast.options() == p2net_models::InferenceOptions::default(),
        "--precision and --skip apply to --method p2net only"
    );
    let poses = a.poses.source()?;
    let options = RefinerOptions {
        rangenet,
        method: a.method,
        device: "cpu".into(),
        weights: a.weights,
        prev: a.prev,
        max_dist: a.max_dist,
        fast: a.fast.options(),
        config: a.config.load()?,
        ..RefinerOptions::default()
    };
    let mut refiner = Refiner::load(a.model.as_deref(), options)?;
    if let Some(n) = refiner.scorer().network() {
        for note in n.notes() {
            eprintln!("note: {note}");
        }
    }
    let scores = match &a.scores {
        Some(root) => ScoreSource::Dir {
            root: root.clone(),
            sequence: a.sequence.clone(),
        },
        None => ScoreSource::Fields(a.score_fields.clone()),
    };
    let options = RefineOptions {
        topic: a.points.clone(),
        out_topic: a.out_topic.clone(),
        scores,
        poses,
    };
    let t0 = std::time::Instant::now();
    let s = p2net_bag::refine(
        &a.bag,
        &a.out,
        &mut refiner,
        &options,
        &mut Bar::new("refine"),
    )?;
    print_rewrite(&s, &a.bag, &a.out, t0.elapsed().as_secs_f64(), a.json)
}

fn import(a: ImportArgs) -> Result<()> {
    let options = ImportOptions {
        topic: a.points.clone(),
        out_topic: a.out_topic.clone(),
        predictions: a.predictions.clone(),
        sequence: a.sequence.clone(),
    };
    let t0 = std::time::Instant::now();
    let s = p2net_bag::import(&a.bag, &a.out, &options, &mut Bar::new("import"))?;
    print_rewrite(&s, &a.bag, &a.out, t0.elapsed().as_secs_f64(), a.json)
}
