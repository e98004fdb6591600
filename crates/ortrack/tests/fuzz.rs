//! Fuzzing on the stable toolchain: every parser of untrusted bytes gets
//! `ORTRACK_FUZZ_CASES` inputs (default 100 000 each), derived by a seeded
//! mutator from valid seeds. Structure-aware where a container would reject
//! random bytes before the interesting code runs: the pickle inside a valid
//! `.pth` zip, the `.npy` inside a valid `.npz`, the JSON header of a
//! safetensors file with its length prefix kept right, numbers and separators
//! in text files; the MP4 index and the Y4M stream of the video sources.
//!
//! Each input must return (`Ok` or `Err`), never panic, and never ask for a
//! single allocation above [`ALLOC_LIMIT`] (a counting allocator watches, per
//! thread), so no header can drive an unchecked allocation. Time per input is
//! bounded by the run's total: the suite runs in seconds.
//!
//! `ORTRACK_FUZZ_SEED` changes the stream; a failure prints the case number
//! and the input (hex) so it can be replayed.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The largest single allocation a parser may request for an input of at
/// most a few kilobytes.
const ALLOC_LIMIT: usize = 64 << 20;

struct Counting;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only records the request size.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        if layout.size() > 16 * ALLOC_LIMIT {
            // Refuse outright rather than exhaust the machine; the check
            // after the case reports it (if the parser survives the refusal).
            return std::ptr::null_mut();
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        if new_size > 16 * ALLOC_LIMIT {
            return std::ptr::null_mut();
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|l| {
        if size > l.get() {
            l.set(size)
        }
    });
}

#[global_allocator]
static ALLOC: Counting = Counting;

fn cases() -> usize {
    std::env::var("ORTRACK_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000)
}

fn rng(target: &str) -> ChaCha8Rng {
    let seed: u64 = std::env::var("ORTRACK_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(21);
    let h = target
        .bytes()
        .fold(seed, |h, b| h.wrapping_mul(0x100_0000_01b3) ^ b as u64);
    ChaCha8Rng::seed_from_u64(h)
}

const INTERESTING: [u64; 12] = [
    0,
    1,
    2,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0xffff,
    0x7fff_ffff,
    0xffff_ffff,
    u64::MAX / 2,
    u64::MAX,
];

/// One to eight byte-level mutations of `data` (a splice partner from `seeds`).
fn mutate(rng: &mut ChaCha8Rng, data: &[u8], seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut d = data.to_vec();
    for _ in 0..rng.random_range(1..=8) {
        let len = d.len();
        match rng.random_range(0..10) {
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                d[i] ^= 1 << rng.random_range(0..8);
            }
            1 if len > 0 => {
                let i = rng.random_range(0..len);
                d[i] = rng.random();
            }
            2 if len > 0 => {
                let i = rng.random_range(0..len);
                d[i] = [0u8, 0xff, 0x7f, 0x80, b'0', b'9', b'\n', b','][rng.random_range(0..8)];
            }
            3 => {
                let i = rng.random_range(0..=len);
                let n = rng.random_range(1..=16);
                let ins: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                d.splice(i..i, ins);
            }
            4 if len > 0 => {
                let i = rng.random_range(0..len);
                let n = rng.random_range(1..=(len - i).min(64));
                d.drain(i..i + n);
            }
            5 if len > 0 => {
                let i = rng.random_range(0..len);
                let n = rng.random_range(1..=(len - i).min(64));
                let copy = d[i..i + n].to_vec();
                let j = rng.random_range(0..=d.len());
                d.splice(j..j, copy);
            }
            6 if len > 0 => {
                d.truncate(rng.random_range(0..len));
            }
            7 | 8 if len >= 8 => {
                // An integer field overwritten with an extreme value.
                let v = INTERESTING[rng.random_range(0..INTERESTING.len())];
                let w = [1usize, 2, 4, 8][rng.random_range(0..4)];
                let i = rng.random_range(0..=len - w);
                let bytes = if rng.random() {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                };
                d[i..i + w].copy_from_slice(&bytes[..w]);
            }
            _ if !seeds.is_empty() => {
                let other = &seeds[rng.random_range(0..seeds.len())];
                if !other.is_empty() && !d.is_empty() {
                    let i = rng.random_range(0..d.len());
                    let j = rng.random_range(0..other.len());
                    d.truncate(i);
                    d.extend_from_slice(&other[j..]);
                }
            }
            _ => {}
        }
    }
    d
}

/// Token-level mutations for the text formats: hostile numbers, separators,
/// blank lines, long runs.
fn mutate_text(rng: &mut ChaCha8Rng, data: &[u8], seeds: &[Vec<u8>]) -> Vec<u8> {
    const TOKENS: [&str; 22] = [
        "inf",
        "-inf",
        "NaN",
        "nan",
        "1e308",
        "-1e308",
        "1e-320",
        "0",
        "-0",
        "1e7",
        "99999999",
        "18446744073709551616",
        ",",
        "\t",
        ";",
        " ",
        "\n",
        "\n\n",
        "\r\n",
        ":",
        "[",
        "]",
    ];
    if rng.random_range(0..3) == 0 {
        return mutate(rng, data, seeds);
    }
    let mut d = data.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        let t = TOKENS[rng.random_range(0..TOKENS.len())].as_bytes();
        let i = rng.random_range(0..=d.len());
        if rng.random() && i < d.len() {
            // Replace the number-ish run at i.
            let end = (i..d.len())
                .find(|&j| !(d[j].is_ascii_alphanumeric() || d[j] == b'.' || d[j] == b'-'))
                .unwrap_or(d.len());
            d.splice(i..end, t.iter().copied());
        } else {
            d.splice(i..i, t.iter().copied());
        }
    }
    d
}

/// Runs `cases()` inputs through `parse`; panics and oversized allocations
/// fail the test with the case to replay.
fn fuzz(
    target: &str,
    seeds: &[Vec<u8>],
    mut input: impl FnMut(&mut ChaCha8Rng, &[Vec<u8>]) -> Vec<u8>,
    mut parse: impl FnMut(&[u8]) -> bool,
) {
    for (i, s) in seeds.iter().enumerate() {
        // The npz seeds are valid archives of valid arrays but not a whole
        // ViT, which the loader then refuses by name.
        assert!(
            parse(s) || target == "npz",
            "{target}: seed {i} does not parse: the harness is broken"
        );
    }
    let mut rng = rng(target);
    let n = cases();
    let (mut ok, mut err) = (0usize, 0usize);
    let start = std::time::Instant::now();
    let mut slowest = std::time::Duration::ZERO;
    for case in 0..n {
        let data = input(&mut rng, seeds);
        LARGEST.with(|l| l.set(0));
        let t = std::time::Instant::now();
        let r = catch_unwind(AssertUnwindSafe(|| parse(&data)));
        slowest = slowest.max(t.elapsed());
        let largest = LARGEST.with(|l| l.get());
        let hex = || {
            data.iter()
                .take(512)
                .map(|b| format!("{b:02x}"))
                .collect::<String>()
        };
        match r {
            Ok(true) => ok += 1,
            Ok(false) => err += 1,
            Err(_) => panic!(
                "{target}: case {case} panicked; input ({} bytes): {}",
                data.len(),
                hex()
            ),
        }
        assert!(
            largest <= ALLOC_LIMIT,
            "{target}: case {case} asked for {largest} bytes at once; input ({} bytes): {}",
            data.len(),
            hex()
        );
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "fuzz {target}: {n} inputs ({ok} accepted, {err} refused), 0 panics, \
         largest allocation <= {ALLOC_LIMIT} B, {secs:.1} s, slowest input {:.1} ms",
        slowest.as_secs_f64() * 1e3
    );
}

// ---- seeds ----

/// A stored (uncompressed) zip of `entries`.
fn zip_of(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut buf = Vec::new();
    {
        let mut z = zip::ZipWriter::new(std::io::Cursor::new(&mut buf));
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        for (name, data) in entries {
            z.start_file(*name, opts).unwrap();
            z.write_all(data).unwrap();
        }
        z.finish().unwrap();
    }
    buf
}

/// Protocol-2 pickle of `{'w': tensor}` as torch.save writes it: a
/// `_rebuild_tensor_v2` of float storage `0` with `shape` and `stride`.
fn state_dict_pickle(shape: &[u8], stride: &[u8], numel: u8) -> Vec<u8> {
    let mut p = vec![0x80, 2, b'}', b'q', 0, b'X', 1, 0, 0, 0, b'w'];
    p.extend(b"ctorch._utils\n_rebuild_tensor_v2\nq\x01(");
    p.extend(b"(X\x07\x00\x00\x00storageq\x02ctorch\nFloatStorage\nq\x03");
    p.extend(b"X\x01\x00\x00\x000X\x03\x00\x00\x00cpuK");
    p.push(numel);
    p.extend(b"tq\x04QK\x00");
    for (dims, _) in [(shape, 0), (stride, 1)] {
        p.push(b'(');
        for &d in dims {
            p.extend([b'K', d]);
        }
        p.push(b't');
    }
    p.extend(b"\x89ccollections\nOrderedDict\nq\x05)Rq\x06tq\x07Rq\x08s.");
    p
}

fn pth(pickle: &[u8], storage: &[u8]) -> Vec<u8> {
    zip_of(&[
        ("archive/data.pkl", pickle),
        ("archive/byteorder", b"little"),
        ("archive/data/0", storage),
        ("archive/version", b"3\n"),
    ])
}

fn npy(shape: &str, descr: &str, body: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut v = b"\x93NUMPY\x01\x00".to_vec();
    v.extend((header.len() as u16).to_le_bytes());
    v.extend(header.as_bytes());
    v.extend(body);
    v
}

fn f32_bytes(n: usize) -> Vec<u8> {
    (0..n)
        .flat_map(|i| (i as f32 * 0.5).to_le_bytes())
        .collect()
}

fn safetensors_with_header(header: &[u8], data: &[u8]) -> Vec<u8> {
    let mut v = (header.len() as u64).to_le_bytes().to_vec();
    v.extend(header);
    v.extend(data);
    v
}

fn safetensors_header() -> Vec<u8> {
    br#"{"__metadata__":{"k":"v"},"a":{"dtype":"F32","shape":[2,3],"data_offsets":[0,24]},"b":{"dtype":"F16","shape":[4],"data_offsets":[24,32]}}"#.to_vec()
}

fn weights_ok(bytes: &[u8]) -> bool {
    ortrack::checkpoint::Weights::from_bytes("fuzz.bin", bytes).is_ok()
}

// ---- targets ----

#[test]
fn fuzz_pth_zip_and_unpickler() {
    let storage = f32_bytes(6);
    let pickles = vec![
        state_dict_pickle(&[2, 3], &[3, 1], 6),
        state_dict_pickle(&[3, 2], &[1, 3], 6),
        state_dict_pickle(&[6], &[1], 6),
    ];
    let seeds: Vec<Vec<u8>> = pickles.iter().map(|p| pth(p, &storage)).collect();
    fuzz(
        "pth",
        &seeds,
        |rng, seeds| {
            if rng.random_range(0..4) == 0 {
                // The container itself damaged.
                let i = rng.random_range(0..seeds.len());
                mutate(rng, &seeds[i], seeds)
            } else {
                // A valid zip around a mutated pickle (and sometimes storage).
                let p = &pickles[rng.random_range(0..pickles.len())];
                let p = mutate(rng, p, &pickles);
                let s = if rng.random_range(0..4) == 0 {
                    mutate(rng, &storage, &[])
                } else {
                    storage.clone()
                };
                pth(&p, &s)
            }
        },
        weights_ok,
    );
}

#[test]
fn fuzz_safetensors_header() {
    let header = safetensors_header();
    let data = f32_bytes(8);
    let seeds = vec![safetensors_with_header(&header, &data)];
    fuzz(
        "safetensors",
        &seeds,
        |rng, seeds| {
            if rng.random_range(0..4) == 0 {
                mutate(rng, &seeds[0], seeds)
            } else {
                let h = mutate_text(rng, &header, &[]);
                safetensors_with_header(&h, &data)
            }
        },
        weights_ok,
    );
}

#[test]
fn fuzz_npy_and_npz() {
    let npys = vec![
        npy("(2, 3)", "<f4", &f32_bytes(6)),
        npy("(4,)", "<f8", &[0u8; 32]),
        npy("()", "<f2", &[0, 0x3c]),
    ];
    let seeds: Vec<Vec<u8>> = npys.clone();
    fuzz(
        "npy",
        &seeds,
        |rng, seeds| {
            let s = &seeds[rng.random_range(0..seeds.len())];
            if rng.random() {
                mutate(rng, s, seeds)
            } else {
                mutate_text(rng, s, seeds)
            }
        },
        |b| ortrack::checkpoint::npz::read_npy(b).is_ok(),
    );
    // The same arrays inside a valid .npz under big_vision names.
    let npz_of = |a: &[u8], b: &[u8]| {
        zip_of(&[
            ("Transformer/encoder_norm/scale.npy", a),
            ("embedding/bias.npy", b),
        ])
    };
    let seeds = vec![npz_of(&npys[0], &npys[1])];
    fuzz(
        "npz",
        &seeds,
        |rng, seeds| {
            if rng.random_range(0..4) == 0 {
                mutate(rng, &seeds[0], seeds)
            } else {
                let i = rng.random_range(0..npys.len());
                let a = mutate(rng, &npys[i], &npys);
                npz_of(&a, &npys[1])
            }
        },
        |b| ortrack::checkpoint::Weights::from_bytes("fuzz.npz", b).is_ok(),
    );
}

#[test]
fn fuzz_yaml_configs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let seeds: Vec<Vec<u8>> = ["smoke.yaml", "ortrack_deit.yaml", "smoke_distill.yaml"]
        .iter()
        .map(|n| std::fs::read(root.join(n)).unwrap())
        .collect();
    fuzz(
        "yaml",
        &seeds,
        |rng, seeds| {
            let i = rng.random_range(0..seeds.len());
            mutate_text(rng, &seeds[i], seeds)
        },
        |b| {
            let text = String::from_utf8_lossy(b);
            ortrack::train::config::RunConfig::from_yaml(&text, "fuzz.yaml", &[]).is_ok()
        },
    );
}

#[test]
fn fuzz_box_and_time_files() {
    use ortrack::eval::results::{parse_boxes, parse_boxes_with, parse_numbers, BoxColumns};
    let seeds = vec![
        b"1,2,3,4\n5.5,6,7,8\nNaN,NaN,NaN,NaN\n".to_vec(),
        b"10\t20\t30\t40\n11\t21\t31\t41\n".to_vec(),
        b"0.013\n0.012\n0.0125\n".to_vec(),
        // x,y,w,h and two flag columns (8 a row would be two boxes run together).
        b"1 2 3 4 0 1\n5 6 7 8 1 1\n".to_vec(),
    ];
    let p = Path::new("fuzz.txt");
    fuzz(
        "boxes",
        &seeds,
        |rng, seeds| {
            let i = rng.random_range(0..seeds.len());
            mutate_text(rng, &seeds[i], seeds)
        },
        |b| {
            let text = String::from_utf8_lossy(b);
            let strict = parse_boxes(&text, p);
            let loose = parse_boxes_with(&text, p, BoxColumns::AtLeast);
            let times = parse_numbers(&text, p);
            // What is accepted is within the documented range.
            for bx in strict.iter().chain(loose.iter()).flatten() {
                for v in bx {
                    assert!(v.is_nan() || v.abs() <= ortrack::eval::results::MAX_COORDINATE);
                }
            }
            if let Ok(t) = &times {
                assert!(t.iter().all(|v| v.is_finite()));
            }
            strict.is_ok() || loose.is_ok() || times.is_ok()
        },
    );
}

#[test]
fn fuzz_coco_json() {
    let seeds = vec![br#"{"info": {"year": 2017}, "licenses": [],
 "annotations": [{"iscrowd": 0, "image_id": 9, "bbox": [1.5, 2.0, 10.0, 12.0], "category_id": 18, "id": 1},
                 {"iscrowd": 1, "image_id": 9, "bbox": [0, 0, 4, 4], "category_id": 1, "id": 2}],
 "images": [{"id": 9, "file_name": "000000000009.jpg", "height": 32, "width": 48}],
 "categories": [{"id": 18, "name": "dog"}]}"#
        .to_vec()];
    fuzz(
        "coco",
        &seeds,
        |rng, seeds| mutate_text(rng, &seeds[0], seeds),
        |b| {
            let name = Path::new("instances.json");
            ortrack::train::data::coco::Coco::from_reader(b, name, "images".into()).is_ok()
        },
    );
}

#[test]
fn fuzz_frame_decoding() {
    let img = image::RgbImage::from_fn(24, 16, |x, y| {
        image::Rgb([(x * 10) as u8, (y * 15) as u8, 128])
    });
    let jpeg = ortrack::data::synth::encode_jpeg(&img, 85).unwrap();
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let seeds = vec![jpeg, png];
    fuzz(
        "frames",
        &seeds,
        |rng, seeds| {
            let i = rng.random_range(0..seeds.len());
            mutate(rng, &seeds[i], seeds)
        },
        |b| ortrack::data::FrameBuf::decode(b, Path::new("fuzz.jpg")).is_ok(),
    );
}

/// A tiny H.264 MP4 from the project's writer: two 32x16 frames.
fn small_mp4() -> Vec<u8> {
    use ortrack::data::FrameBuf;
    let mut w = ortrack::data::video::Mp4VideoWriter::new(std::io::Cursor::new(Vec::new()), 10.0);
    for k in 0..2u8 {
        let px: Vec<u8> = (0..32 * 16 * 3)
            .map(|i| (i as u8).wrapping_mul(k + 3))
            .collect();
        w.write(&FrameBuf::from_raw(px, 32, 16).unwrap()).unwrap();
    }
    w.finish().unwrap().into_inner()
}

#[test]
fn fuzz_mp4_container() {
    // The container index (box tree, sample tables, avcC) and every sample read
    // back through it; the H.264 payload itself is OpenH264's to decode.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fuzz.mp4");
    let seeds = vec![small_mp4()];
    fuzz(
        "mp4",
        &seeds,
        |rng, seeds| mutate(rng, &seeds[0], seeds),
        |b| {
            std::fs::write(&path, b).unwrap();
            let Ok(mut r) = ortrack::data::video::mp4::Mp4Reader::open(&path) else {
                return false;
            };
            let mut buf = Vec::new();
            loop {
                match r.read_sample(&mut buf) {
                    Ok(true) => {}
                    Ok(false) => return true,
                    Err(_) => return false,
                }
            }
        },
    );
}

#[test]
fn fuzz_y4m_stream() {
    let mut y4m = b"YUV4MPEG2 W8 H6 F25:1 Ip A1:1 C420jpeg XYSCSS=420JPEG\n".to_vec();
    for k in 0..2u8 {
        y4m.extend_from_slice(b"FRAME\n");
        y4m.extend((0..8 * 6 + 2 * 4 * 3).map(|i| (i as u8).wrapping_mul(k + 5)));
    }
    let seeds = vec![y4m];
    fuzz(
        "y4m",
        &seeds,
        |rng, seeds| mutate_text(rng, &seeds[0], seeds),
        |b| {
            let input = Box::new(std::io::Cursor::new(b.to_vec()));
            let Ok(s) = ortrack::data::video::Y4mSource::new(input, "fuzz.y4m") else {
                return false;
            };
            let mut src = ortrack::data::FrameSource::Y4m(Box::new(s));
            loop {
                match src.next_frame() {
                    Ok(Some(_)) => {}
                    Ok(None) => return true,
                    Err(_) => return false,
                }
            }
        },
    );
}
