//! Accuracy on points GDC never saw: 8 frames of a synthetic drive at KITTI size (375×1242),
//! 4 beams given to GDC, the scan's 60 other beams held out as ground truth. GDC must bring the
//! prediction closer to the held-out points, and the fast solver must be no less accurate than
//! the reference one (issue 11: within 0.5 %; it gives the same bits, so the same figures).

#[path = "../benches/common/mod.rs"]
mod common;

use common::held_out_scores as scores;
use fd_gdc::GdcParams;

#[test]
fn gdc_improves_held_out_accuracy_and_the_fast_solver_is_as_accurate() {
    let params = GdcParams::fusiondepth_beams();
    let mut totals = [[0.0f64; 2]; 3]; // prediction, fast, reference: [AbsRel, RMSE]
    for index in 0..8 {
        let f = common::drive_frame(index);
        let truth = f
            .held_out
            .as_ref()
            .expect("synthetic frames hold out beams");
        let (fast, reference) = common::with_both_solvers(&f, &params);
        let band = &fast.masks.free;
        let rows = [
            scores(&f.pred, truth, band),
            scores(&fast.depth_m, truth, band),
            scores(&reference.depth_m, truth, band),
        ];
        eprintln!(
            "[{}] {} held-out points in the band: AbsRel / RMSE prediction {:.4} / {:.3} m, \
             fast {:.4} / {:.3} m, reference {:.4} / {:.3} m ({} and {} CG iterations)",
            f.label,
            rows[0].2,
            rows[0].0,
            rows[0].1,
            rows[1].0,
            rows[1].1,
            rows[2].0,
            rows[2].1,
            fast.cg.iterations,
            reference.cg.iterations
        );
        assert!(
            rows[0].2 > 2000,
            "{}: {} held-out points",
            f.label,
            rows[0].2
        );
        for (total, row) in totals.iter_mut().zip(&rows) {
            total[0] += row.0;
            total[1] += row.1;
        }
    }
    let [pred, fast, reference] = totals.map(|t| t.map(|v| v / 8.0));
    eprintln!(
        "mean over 8 frames: AbsRel / RMSE prediction {:.4} / {:.3} m, fast {:.4} / {:.3} m, \
         reference {:.4} / {:.3} m",
        pred[0], pred[1], fast[0], fast[1], reference[0], reference[1]
    );
    assert!(
        fast[0] < 0.9 * pred[0] && fast[1] < pred[1],
        "GDC did not move the prediction towards the held-out points"
    );
    for metric in 0..2 {
        assert!(
            fast[metric] <= reference[metric] * 1.005,
            "the fast solver is less accurate: {fast:?} against {reference:?}"
        );
    }
}
