//! Throughput of the training-data pipeline on its own: JPEG decoding, sampling,
//! joint and per-crop augmentation, `sample_target` crops, normalisation, heat maps
//! and Cox masking, on synthetic GOT-10k-layout data (640x360 JPEG frames).
//!
//! `cargo bench -p ortrack --bench train_data`; the `pairs` throughput is pairs/s.

use std::path::Path;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use ortrack::train::data::got10k::{Got10k, Got10kSplit};
use ortrack::train::data::loader::{Loader, LoaderConfig, PairSource};
use ortrack::train::data::{Processing, ProcessingConfig, Sampler, SamplerConfig, TrackingDataset};
use ortrack::train::masking::{Masking, MaskingKind};

/// Writes `seqs` sequences of `frames` 640x360 JPEGs: textured ground and a moving box.
fn write_dataset(root: &Path, seqs: usize, frames: usize) {
    let mut list = String::new();
    for s in 0..seqs {
        let name = format!("GOT-10k_Train_{:06}", s + 1);
        list.push_str(&name);
        list.push('\n');
        let dir = root.join(&name);
        std::fs::create_dir_all(&dir).unwrap();
        let mut gt = String::new();
        for f in 0..frames {
            let (x, y, w, h) = (100 + 3 * f as u32 + 20 * s as u32, 120 + f as u32, 60, 40);
            gt.push_str(&format!("{x},{y},{w},{h}\n"));
            let img = image::RgbImage::from_fn(640, 360, |px, py| {
                if px >= x && px < x + w && py >= y && py < y + h {
                    image::Rgb([220, 60, 40])
                } else {
                    let n =
                        (px.wrapping_mul(2654435761) ^ py.wrapping_mul(40503) ^ (f as u32 * 97))
                            >> 24;
                    image::Rgb([
                        (px / 3 % 120) as u8 + (n as u8 >> 2),
                        (py / 2 % 140) as u8,
                        70 + (n as u8 >> 3),
                    ])
                }
            });
            img.save(dir.join(format!("{:08}.jpg", f + 1))).unwrap();
        }
        std::fs::write(dir.join("groundtruth.txt"), gt).unwrap();
        std::fs::write(dir.join("absence.label"), "0\n".repeat(frames)).unwrap();
        std::fs::write(dir.join("cover.label"), "8\n".repeat(frames)).unwrap();
    }
    std::fs::write(root.join("list.txt"), list).unwrap();
}

fn source(root: &Path) -> Arc<PairSource> {
    let ds: Arc<dyn TrackingDataset> = Arc::new(Got10k::open(root, Got10kSplit::All).unwrap());
    let sampler = Sampler::new(vec![ds], SamplerConfig::default()).unwrap();
    let processing = Processing::new(ProcessingConfig::default()).unwrap();
    let masking = Masking::new(MaskingKind::Cox, 128, 128, 16, 0.3).unwrap();
    Arc::new(PairSource::new(sampler, processing, 1).with_masking(masking))
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), 4, 30);
    let src = source(dir.path());
    let mut g = c.benchmark_group("train_data");
    g.sample_size(10)
        .measurement_time(std::time::Duration::from_secs(6));
    g.throughput(Throughput::Elements(1));
    let frame = dir.path().join("GOT-10k_Train_000001/00000001.jpg");
    g.bench_function("decode_640x360_jpeg", |b| {
        b.iter(|| ortrack::train::data::load_frame(&frame).unwrap())
    });
    let mut i = 0u64;
    g.bench_function("pairs/1_thread", |b| {
        b.iter(|| {
            i += 1;
            src.sample(0, i).unwrap()
        })
    });
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    let batch = 32;
    g.throughput(Throughput::Elements(batch as u64));
    let cfg = LoaderConfig {
        batch_size: batch,
        samples_per_epoch: batch * 1_000_000,
        num_workers: workers,
        prefetch: 2,
    };
    let mut loader = Loader::new(src.clone(), &cfg, 0, 0).unwrap();
    g.bench_function(
        format!("pairs/loader_{workers}_workers_batch_{batch}"),
        |b| b.iter(|| loader.next().unwrap().unwrap()),
    );
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
