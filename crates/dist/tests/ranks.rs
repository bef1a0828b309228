//! Real multi-process groups on 127.0.0.1: the test binary starts copies of itself as the ranks
//! (with the variables torchrun would set) and checks what each one saw.

use std::time::{Duration, Instant};

use fd_dist::data_parallel::{average_gradients, broadcast_tensors, verify_replicas};
use fd_dist::{Collective, DistError, ProcessGroup, ReduceOp, WorldEnv};
use fd_testutil::ranks::{expect_all_succeed, spawn_test_ranks};
use tch::{Kind, Tensor};

const CHILD: &str = "FD_DIST_TEST_CHILD";

/// Two copies of this test binary running only `test`, as ranks 0 and 1.
fn spawn_ranks(test: &str) -> Vec<std::process::Child> {
    spawn_test_ranks(test, 2, &[(CHILD, std::ffi::OsStr::new("1"))])
}

fn is_child() -> bool {
    std::env::var_os(CHILD).is_some()
}

fn group(timeout: Duration) -> ProcessGroup {
    let env = WorldEnv::from_env().expect("launcher variables");
    ProcessGroup::new(&env, timeout).expect("join the group")
}

#[test]
fn collectives_agree_across_two_ranks() {
    if !is_child() {
        expect_all_succeed(spawn_ranks("collectives_agree_across_two_ranks"));
        return;
    }
    let g = group(Duration::from_secs(60));
    let rank = g.rank() as f64;

    let mut t = Tensor::from_slice(&[1.0f32 + rank as f32, 10.0, -(rank as f32)]);
    g.all_reduce(&mut t, ReduceOp::Sum).unwrap();
    assert_eq!(Vec::<f32>::try_from(&t).unwrap(), vec![3.0, 20.0, -1.0]);
    let mut m = Tensor::from_slice(&[rank]);
    g.all_reduce(&mut m, ReduceOp::Max).unwrap();
    assert_eq!(m.double_value(&[0]), 1.0);

    let mut b = Tensor::from_slice(&[rank + 5.0, rank * 2.0]);
    g.broadcast(&mut b, 1).unwrap();
    assert_eq!(Vec::<f64>::try_from(&b).unwrap(), vec![6.0, 2.0]);

    let gathered = g
        .all_gather(&Tensor::from_slice(&[rank, rank * rank]))
        .unwrap();
    assert_eq!(gathered.size(), vec![2, 2]);
    assert_eq!(
        Vec::<f64>::try_from(gathered.reshape(-1)).unwrap(),
        vec![0.0, 0.0, 1.0, 1.0]
    );
    g.barrier().unwrap();

    // Weights differ per rank until rank 0's are broadcast; a bucket holds both dtypes' tensors.
    let weights = vec![
        Tensor::full([3, 4], rank, (Kind::Float, tch::Device::Cpu)),
        Tensor::full([7], 2.0 * rank + 1.0, (Kind::Double, tch::Device::Cpu)),
        Tensor::full([2], -rank, (Kind::Float, tch::Device::Cpu)),
    ];
    assert!(verify_replicas(&g, &weights, 7).is_err());
    broadcast_tensors(&g, &weights, 0).unwrap();
    assert_eq!(weights[1].double_value(&[3]), 1.0);
    verify_replicas(&g, &weights, 8).unwrap();

    // Gradient of sum((rank+1) * w) is rank+1: the mean over ranks 1 and 2 is 1.5.
    let w = Tensor::zeros([5], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
    (&w * (rank + 1.0)).sum(Kind::Float).backward();
    let stats = average_gradients(&g, std::slice::from_ref(&w)).unwrap();
    assert_eq!(Vec::<f32>::try_from(w.grad()).unwrap(), vec![1.5; 5]);
    assert_eq!((stats.calls, stats.bytes), (1, 20));
}

#[test]
fn diverged_replicas_name_the_step() {
    if !is_child() {
        expect_all_succeed(spawn_ranks("diverged_replicas_name_the_step"));
        return;
    }
    let g = group(Duration::from_secs(60));
    let w = vec![Tensor::from_slice(&[1.0f32, g.rank() as f32 * 1e-3])];
    match verify_replicas(&g, &w, 42) {
        Err(DistError::Diverged { step, checksums }) => {
            assert_eq!(step, 42);
            assert_eq!(checksums.len(), 2);
        }
        other => panic!("expected a divergence error, got {other:?}"),
    }
}

/// Rank 1 exits after the first collective; rank 0's next one must fail well inside the timeout
/// and name rank 1.
#[test]
fn a_dead_rank_is_named_by_the_survivor() {
    if !is_child() {
        let started = Instant::now();
        expect_all_succeed(spawn_ranks("a_dead_rank_is_named_by_the_survivor"));
        assert!(
            started.elapsed() < Duration::from_secs(50),
            "took {:?}",
            started.elapsed()
        );
        return;
    }
    let timeout = Duration::from_secs(40);
    let g = group(timeout);
    g.barrier().unwrap();
    if g.rank() == 1 {
        // As a crash would: no destructor, no goodbye.
        std::process::exit(0);
    }
    let started = Instant::now();
    let mut t = Tensor::from_slice(&[1.0f32]);
    let err = g.all_reduce(&mut t, ReduceOp::Sum).unwrap_err();
    eprintln!("rank 0 saw: {err} (after {:?})", started.elapsed());
    match &err {
        DistError::Collective {
            rank: 0,
            collective: Collective::AllReduce,
            missing,
            ..
        } => assert_eq!(missing, &vec![1], "{err}"),
        other => panic!("expected a collective error, got {other:?}"),
    }
    assert!(err.to_string().contains("rank 1 stopped or hung"), "{err}");
    assert!(started.elapsed() < timeout, "{:?}", started.elapsed());
}

/// Rank 1 stops answering (it sleeps past the timeout); rank 0 times out and names it.
#[test]
fn a_hung_rank_is_named_after_the_timeout() {
    if !is_child() {
        let mut children = spawn_ranks("a_hung_rank_is_named_after_the_timeout");
        let mut hung = children.pop().expect("rank 1");
        let result = std::panic::catch_unwind(|| expect_all_succeed(children));
        let _ = hung.kill();
        let _ = hung.wait();
        if let Err(panic) = result {
            std::panic::resume_unwind(panic);
        }
        return;
    }
    let timeout = Duration::from_secs(4);
    let g = group(timeout);
    g.barrier().unwrap();
    if g.rank() == 1 {
        std::thread::sleep(Duration::from_secs(120));
        return;
    }
    let started = Instant::now();
    let mut t = Tensor::from_slice(&[1.0f32]);
    let err = g.all_reduce(&mut t, ReduceOp::Sum).unwrap_err();
    let waited = started.elapsed();
    eprintln!("rank 0 saw: {err} (after {waited:?})");
    assert!(
        waited >= timeout - Duration::from_millis(500) && waited < timeout * 4,
        "{waited:?}: {err}"
    );
    assert!(err.to_string().contains("rank 1 stopped or hung"), "{err}");
}
