use std::sync::atomic::AtomicUsize;
use std::time::Instant;

use semlink_nn::classes::SemanticClass;
use semlink_nn::segment::LabelMap;
use semlink_rgbd::RgbdFrame;

use super::*;
use crate::pipeline::stages::SkipPolicy;

/// Labels every pixel alike after `delay`, counting its calls.
struct Uniform {
    classes: ClassList,
    delay: Duration,
    calls: Arc<AtomicUsize>,
}

impl Segmenter for Uniform {
    fn classes(&self) -> &ClassList {
        &self.classes
    }

    fn segment(
        &self,
        _rgb: &image::RgbImage,
        _depth: Option<(&semlink_rgbd::DepthImage, f32)>,
        w: u32,
        h: u32,
    ) -> semlink_nn::NnResult<LabelMap> {
        std::thread::sleep(self.delay);
        self.calls.fetch_add(1, Ordering::Relaxed);
        let logits = tch::Tensor::zeros([1, 2, i64::from(h), i64::from(w)], tch::kind::FLOAT_CPU);
        LabelMap::from_logits(&logits, w, h)
    }
}

fn pool(threads: usize, delay_ms: u64) -> (SegmentationPool, Arc<AtomicUsize>) {
    let calls = Arc::new(AtomicUsize::new(0));
    let classes = ClassList::new(
        ["floor", "wall"]
            .iter()
            .map(|n| SemanticClass {
                name: (*n).into(),
                color: [1, 2, 3],
            })
            .collect(),
    )
    .expect("classes");
    let segmenters = (0..threads)
        .map(|_| {
            Box::new(Uniform {
                classes: classes.clone(),
                delay: Duration::from_millis(delay_ms),
                calls: Arc::clone(&calls),
            }) as Box<dyn Segmenter>
        })
        .collect();
    (
        SegmentationPool::with_segmenters(segmenters).expect("pool"),
        calls,
    )
}

/// The fixture's first frame, restamped.
fn input(frame: &Arc<RgbdFrame>, k: &semlink_proto::Intrinsics, stamp: u64) -> SegmentInput {
    let mut f = (**frame).clone();
    f.rgb_stamp_ns = stamp;
    SegmentInput {
        frame: Arc::new(f),
        intrinsics: k.clone(),
        received: Instant::now(),
    }
}

fn fixture_frame() -> (Arc<RgbdFrame>, semlink_proto::Intrinsics) {
    let dir =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tum_fr1_rpy_5");
    let dump = semlink_rgbd::tum::TumDump::open(&dir).expect("fixture");
    (
        Arc::new(dump.load(0).expect("frame")),
        dump.intrinsics().expect("intrinsics").clone(),
    )
}

/// As an offline feeder puts a frame: waiting on a thread outside the stage pools.
fn put_when_empty(queue: &SkipQueue<SegmentInput>, stamp_ns: u64, input: SegmentInput) {
    crate::pipeline::stage_pool::tracking().block_on(queue.put_when_empty(stamp_ns, input));
}

fn join(
    pool: &SegmentationPool,
) -> (
    Arc<SkipQueue<SegmentInput>>,
    Receiver<CloudResult<SegmentedFrame>>,
) {
    let queue = Arc::new(SkipQueue::new(4));
    let scans = pool.join(Arc::clone(&queue), Arc::new(|_| {}), 4.0, 0.05);
    (queue, scans)
}

#[test]
fn one_thread_serves_every_run_in_turn_each_in_order() {
    let (pool, calls) = pool(1, 2);
    let (frame, k) = fixture_frame();
    let mut runs: Vec<_> = (0..3).map(|_| join(&pool)).collect();
    assert_eq!(pool.runs(), 3);
    // Every frame, as `SkipPolicy::EveryFrame` feeds them: each feeder waits for the pool.
    let _ = SkipPolicy::EveryFrame;
    let feeders: Vec<_> = runs
        .iter()
        .enumerate()
        .map(|(r, (queue, _))| {
            let (queue, frame, k) = (Arc::clone(queue), Arc::clone(&frame), k.clone());
            std::thread::spawn(move || {
                for i in 1..=5u64 {
                    put_when_empty(&queue, i, input(&frame, &k, r as u64 * 100 + i));
                }
                queue.close();
            })
        })
        .collect();
    for (r, (_, scans)) in runs.iter_mut().enumerate() {
        // The run's input ends (its sender dropped) once its queue is closed and empty.
        let stamps: Vec<u64> = std::iter::from_fn(|| scans.blocking_recv())
            .map(|s| s.expect("scan").stamp_ns)
            .collect();
        let want: Vec<u64> = (1..=5).map(|i| r as u64 * 100 + i).collect();
        assert_eq!(stamps, want, "run {r}");
    }
    for f in feeders {
        f.join().expect("feeder");
    }
    assert_eq!(calls.load(Ordering::Relaxed), 15);
    assert_eq!(pool.runs(), 0, "finished runs leave the pool");
    assert_eq!(pool.threads(), 1);
}

#[test]
fn a_run_nobody_reads_holds_up_no_other_run() {
    let (pool, _) = pool(1, 1);
    let (frame, k) = fixture_frame();
    let (stuck, _stuck_scans) = join(&pool);
    let (queue, mut scans) = join(&pool);
    // The stuck run's first scan fills its channel, the next is parked, the rest wait
    // in its queue; the other run's frames go through meanwhile.
    for i in 1..=4 {
        stuck.put(i, input(&frame, &k, i));
    }
    for i in 1..=3u64 {
        put_when_empty(&queue, i, input(&frame, &k, 1000 + i));
        // The timer exists only inside a runtime: made there.
        let wait = async { tokio::time::timeout(Duration::from_secs(10), scans.recv()).await };
        let scan = crate::pipeline::stage_pool::tracking()
            .block_on(wait)
            .ok()
            .flatten()
            .expect("served")
            .expect("scan");
        assert_eq!(scan.stamp_ns, 1000 + i);
    }
}

#[test]
fn a_run_whose_mapping_ended_leaves_and_its_queue_closes() {
    let (pool, _) = pool(1, 1);
    let (frame, k) = fixture_frame();
    let (queue, scans) = join(&pool);
    drop(scans);
    queue.put(1, input(&frame, &k, 1));
    let deadline = Instant::now() + Duration::from_secs(10);
    while !queue.is_closed() {
        assert!(Instant::now() < deadline, "the queue was never closed");
        std::thread::sleep(Duration::from_millis(5));
    }
    // A closed queue drops a frame at once: its feeder never waits.
    assert_eq!(queue.put(2, input(&frame, &k, 2)), 1);
    put_when_empty(&queue, 3, input(&frame, &k, 3));
    while pool.runs() > 0 {
        assert!(Instant::now() < deadline, "the run never left");
        std::thread::sleep(Duration::from_millis(5));
    }
}
