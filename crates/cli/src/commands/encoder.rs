//! `neonav encoder train`: pre-trains a learned encoder's CNN on many homes' views and
//! writes it where a recipe's `backbone` (or `--backbone DIR`) can name it.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use neonav_env::Modality;
use neonav_model::config::BackboneConfig;
use neonav_model::recipe::parse_modality;
use neonav_model::training::pretrain::{PretrainOptions, pretrain};

use crate::commands::device::{DeviceKind, device};
use crate::progress;

#[derive(Subcommand)]
pub enum EncoderCommand {
    /// Train a CNN on view/goal pairs (how far apart, what is where) and save it frozen.
    Train(EncoderTrainArgs),
}

#[derive(Args)]
pub struct EncoderTrainArgs {
    /// Dataset whose train split's homes the CNN learns from.
    #[arg(long)]
    data: PathBuf,
    /// Dataset whose test split's homes score it (never trained on).
    #[arg(long)]
    eval_data: Option<PathBuf>,
    /// Directory to write `backbone.safetensors` and `backbone.json` into (refused if it
    /// already holds a backbone).
    #[arg(long)]
    out: PathBuf,
    /// Input images: depth, rgb or rgb-d (the navigator's recipe must read the same).
    #[arg(long, value_parser = parse_modality, default_value = "rgb-d")]
    modality: Modality,
    /// Channels of the first convolution (doubling down to 4×4).
    #[arg(long, default_value_t = BackboneConfig::new().cnn_width)]
    cnn_width: usize,
    /// Feature size.
    #[arg(long, default_value_t = BackboneConfig::new().feature)]
    feature: usize,
    /// Training homes to load, the first of the split (0: all).
    #[arg(long, default_value_t = 0)]
    homes: usize,
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    /// View/goal pairs per update.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Held-out pairs scored at the end (and every --eval-every updates).
    #[arg(long, default_value_t = 2000)]
    eval_pairs: usize,
    #[arg(long, default_value_t = 0)]
    eval_every: u64,
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
}

pub fn run(cmd: EncoderCommand) -> Result<()> {
    let EncoderCommand::Train(args) = cmd;
    let mut opts = PretrainOptions::new(args.data.clone(), args.out.clone());
    opts.eval_data = args.eval_data.clone();
    opts.modality = args.modality;
    opts.backbone = BackboneConfig::new()
        .with_cnn_width(args.cnn_width)
        .with_feature(args.feature);
    opts.homes = args.homes;
    opts.steps = args.steps;
    opts.batch = args.batch;
    opts.learning_rate = args.lr;
    opts.seed = args.seed;
    opts.eval_pairs = args.eval_pairs;
    opts.eval_every = args.eval_every;
    let dev = device(args.device)?.autodiff();
    let bar = progress::bar(args.steps, "encoder");
    let report = pretrain(&opts, &dev, |p| {
        bar.set_position(p.step);
        bar.set_message(format!(
            "distance {:.3} layout {:.3} {:.0} pairs/s",
            p.distance_loss, p.layout_loss, p.pairs_per_s
        ));
        if let Some(s) = p.held_out {
            tracing::info!(
                step = p.step,
                accuracy = s.accuracy,
                within_one = s.within_one,
                majority = s.majority,
                distance_loss = s.distance_loss,
                layout_loss = s.layout_loss,
                "held-out pairs"
            );
        }
    })
    .with_context(|| format!("training an encoder into {}", args.out.display()))?;
    bar.finish_and_clear();
    println!(
        "trained {} updates on {} homes ({} classes) in {:.0} s; wrote {}",
        report.steps,
        report.homes,
        report.classes,
        report.seconds,
        report.weights.display()
    );
    if let Some(s) = report.held_out {
        println!(
            "held-out pairs: {} — distance class right {:.3} (within one {:.3}; always the commonest {:.3}), layout loss {:.3}",
            s.pairs, s.accuracy, s.within_one, s.majority, s.layout_loss
        );
    }
    Ok(())
}
