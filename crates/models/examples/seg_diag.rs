//! Eval-mode vs batch-statistics accuracy of a trained run on a few frames.
use p2net_kitti::{Dataset, LabelConfig};
use p2net_models::segmenters::{Device, Net, load_run_config, random_subset};

fn acc(logits: Vec<f32>, q: usize, gt: &[u32]) -> f64 {
    let mut right = 0;
    let mut tot = 0;
    for (i, g) in gt.iter().enumerate() {
        if *g == 0 {
            continue;
        }
        let row = &logits[i * q..(i + 1) * q];
        let best = (1..q).max_by(|&a, &b| row[a].total_cmp(&row[b])).unwrap();
        tot += 1;
        right += (best as u32 == *g) as usize;
    }
    right as f64 / tot as f64
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let run = std::path::PathBuf::from(&a[1]);
    let ds = Dataset::open(&a[2]).unwrap();
    let cfg = load_run_config(&run).unwrap();
    let labels = LabelConfig::semantic_kitti();
    let lut = labels.raw_to_train();
    let dev = Device::flex();
    let ad = dev.clone().autodiff();
    let bytes = std::fs::read(run.join("last.safetensors")).unwrap();
    let eval = Net::from_safetensors(&cfg.net, bytes.clone(), &dev).unwrap();
    let train = Net::from_safetensors(&cfg.net, bytes, &ad).unwrap();
    if let Net::PointNet(m) = &eval {
        for (name, mlp) in [
            ("local", &m.local),
            ("global", &m.global),
            ("head", &m.head),
        ] {
            for (i, bn) in mlp.norms.iter().enumerate() {
                let rm: Vec<f32> = bn
                    .running_mean
                    .value()
                    .into_data()
                    .convert::<f32>()
                    .try_into_vec()
                    .unwrap();
                let rv: Vec<f32> = bn
                    .running_var
                    .value()
                    .into_data()
                    .convert::<f32>()
                    .try_into_vec()
                    .unwrap();
                println!(
                    "{name}.{i}: running mean[0..4] {:?} var[0..4] {:?}",
                    &rm[..4],
                    &rv[..4]
                );
            }
        }
        // Actual batch stats of local.0 pre-BN on one frame.
        let seq = ds.sequence("00").unwrap();
        let scan = seq.read_scan(0).unwrap();
        let keep = random_subset(scan.len(), cfg.train.points, 1);
        let xyz: Vec<[f32; 3]> = keep.iter().map(|&i| scan.xyz[i as usize]).collect();
        let rem: Vec<f32> = keep.iter().map(|&i| scan.remission[i as usize]).collect();
        let p = cfg.net.prepare(&xyz, &rem);
        let x = burn::tensor::Tensor::<2>::from_data(
            burn::tensor::TensorData::new(p.input.clone(), [p.n, 4]),
            &dev,
        );
        let h = m.local.layers[0].forward(x);
        let mean: Vec<f32> = h
            .clone()
            .mean_dim(0)
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .unwrap();
        let var: Vec<f32> = h
            .var(0)
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .unwrap();
        println!("local.0 batch mean {:?} var {:?}", &mean[..4], &var[..4]);
    }
    for s in ["00", "03"] {
        let seq = ds.sequence(s).unwrap();
        for &f in seq.frames.iter().take(3) {
            let scan = seq.read_scan(f).unwrap();
            let gt = seq.read_labels(f, scan.len()).unwrap();
            let keep = random_subset(scan.len(), cfg.train.points, 1);
            let xyz: Vec<[f32; 3]> = keep.iter().map(|&i| scan.xyz[i as usize]).collect();
            let rem: Vec<f32> = keep.iter().map(|&i| scan.remission[i as usize]).collect();
            let g: Vec<u32> = keep
                .iter()
                .map(|&i| lut.get(gt[i as usize] & 0xFFFF).unwrap_or(0))
                .collect();
            let p = cfg.net.prepare(&xyz, &rem);
            let le: Vec<f32> = eval
                .forward(&p, &dev)
                .into_data()
                .convert::<f32>()
                .try_into_vec()
                .unwrap();
            let lt: Vec<f32> = train
                .forward(&p, &ad)
                .into_data()
                .convert::<f32>()
                .try_into_vec()
                .unwrap();
            println!(
                "seq {s} frame {f}: eval acc {:.3}  batch-stat acc {:.3}",
                acc(le, 20, &g),
                acc(lt, 20, &g)
            );
        }
    }
}
