//! CIoU (Zheng et al., AAAI 2020) between two boxes given as centre and size, with its
//! gradient with respect to the predicted box, by hand.
//!
//! `L = 1 - IoU + rho^2 / c^2 + alpha v`, `v = 4 / pi^2 (atan(w_t / h_t) - atan(w / h))^2`,
//! `alpha = v / (1 - IoU + v)`. Unlike the paper, which holds alpha as a constant weight, the
//! gradient here includes alpha's dependence on the box, so that it is exactly the gradient
//! of the loss that is reported (and checked by finite differences).

/// A box as centre `(x, y)` and size `(w, h)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentreBox {
    /// Centre x.
    pub x: f64,
    /// Centre y.
    pub y: f64,
    /// Width.
    pub w: f64,
    /// Height.
    pub h: f64,
}

impl CentreBox {
    /// The box with these left, top, right and bottom edges.
    pub fn from_edges(b: &crate::boxes::BBox) -> Self {
        Self {
            x: (b.left as f64 + b.right as f64) / 2.0,
            y: (b.top as f64 + b.bottom as f64) / 2.0,
            w: (b.right - b.left) as f64,
            h: (b.bottom - b.top) as f64,
        }
    }

    fn edges(&self) -> (f64, f64, f64, f64) {
        (
            self.x - self.w / 2.0,
            self.y - self.h / 2.0,
            self.x + self.w / 2.0,
            self.y + self.h / 2.0,
        )
    }

    /// The area of the overlap.
    fn intersection(&self, other: &CentreBox) -> f64 {
        let (l1, t1, r1, b1) = self.edges();
        let (l2, t2, r2, b2) = other.edges();
        let iw = (r1.min(r2) - l1.max(l2)).max(0.0);
        let ih = (b1.min(b2) - t1.max(t2)).max(0.0);
        iw * ih
    }

    /// The share of this box's area that `other` covers (0 for an empty box).
    pub fn covered_by(&self, other: &CentreBox) -> f64 {
        let area = self.w * self.h;
        if area > 0.0 {
            self.intersection(other) / area
        } else {
            0.0
        }
    }

    /// Intersection over union.
    pub fn iou(&self, other: &CentreBox) -> f64 {
        let inter = self.intersection(other);
        let union = self.w * self.h + other.w * other.h - inter;
        if union > 0.0 {
            inter / union
        } else {
            0.0
        }
    }
}

/// The CIoU loss, its gradient `[dx, dy, dw, dh]` with respect to `pred`, and the IoU.
pub fn ciou_loss(pred: &CentreBox, target: &CentreBox) -> (f64, [f64; 4], f64) {
    let (l1, t1, r1, b1) = pred.edges();
    let (l2, t2, r2, b2) = target.edges();
    // Intersection, with the derivative of each clipped side wrt the prediction's edges.
    let (il, ir) = (l1.max(l2), r1.min(r2));
    let (it, ib) = (t1.max(t2), b1.min(b2));
    let (iw, ih) = ((ir - il).max(0.0), (ib - it).max(0.0));
    let inter = iw * ih;
    let union = pred.w * pred.h + target.w * target.h - inter;
    let iou = inter / union;
    // d(iw)/d(l1), d(iw)/d(r1), d(ih)/d(t1), d(ih)/d(b1). Where edges coincide the two
    // one-sided slopes are averaged, so that a perfect box has zero gradient.
    let inside = |a: f64, b: f64| {
        if a < b {
            1.0
        } else if a == b {
            0.5
        } else {
            0.0
        }
    };
    let (active_w, active_h) = (iw > 0.0, ih > 0.0);
    let diw_dl1 = if active_w { -inside(l2, l1) } else { 0.0 };
    let diw_dr1 = if active_w { inside(r1, r2) } else { 0.0 };
    let dih_dt1 = if active_h { -inside(t2, t1) } else { 0.0 };
    let dih_db1 = if active_h { inside(b1, b2) } else { 0.0 };
    // l1 = x - w/2, r1 = x + w/2 (same for y/h).
    let diw = [diw_dl1 + diw_dr1, 0.0, 0.5 * (diw_dr1 - diw_dl1), 0.0];
    let dih = [0.0, dih_dt1 + dih_db1, 0.0, 0.5 * (dih_db1 - dih_dt1)];
    let mut d_iou = [0.0; 4];
    for i in 0..4 {
        let d_inter = diw[i] * ih + iw * dih[i];
        let d_area = [0.0, 0.0, pred.h, pred.w][i];
        let d_union = d_area - d_inter;
        d_iou[i] = (d_inter * union - inter * d_union) / (union * union);
    }
    // Centre distance over the enclosing box's diagonal.
    let (cl, cr) = (l1.min(l2), r1.max(r2));
    let (ct, cb) = (t1.min(t2), b1.max(b2));
    let (cw, chh) = (cr - cl, cb - ct);
    let c2 = cw * cw + chh * chh + 1e-12;
    let (dx, dy) = (pred.x - target.x, pred.y - target.y);
    let rho2 = dx * dx + dy * dy;
    // d(cw)/d(pred): cl depends on l1 when l1 < l2, cr on r1 when r1 > r2.
    let dcl_dl1 = if l1 < l2 { 1.0 } else { 0.0 };
    let dcr_dr1 = if r1 > r2 { 1.0 } else { 0.0 };
    let dct_dt1 = if t1 < t2 { 1.0 } else { 0.0 };
    let dcb_db1 = if b1 > b2 { 1.0 } else { 0.0 };
    let dcw = [dcr_dr1 - dcl_dl1, 0.0, 0.5 * (dcr_dr1 + dcl_dl1), 0.0];
    let dch = [0.0, dcb_db1 - dct_dt1, 0.0, 0.5 * (dcb_db1 + dct_dt1)];
    let drho2 = [2.0 * dx, 2.0 * dy, 0.0, 0.0];
    let mut d_dist = [0.0; 4];
    for i in 0..4 {
        let dc2 = 2.0 * cw * dcw[i] + 2.0 * chh * dch[i];
        d_dist[i] = (drho2[i] * c2 - rho2 * dc2) / (c2 * c2);
    }
    // Aspect-ratio consistency.
    let k = 4.0 / (std::f64::consts::PI * std::f64::consts::PI);
    let diff = (target.w / target.h).atan() - (pred.w / pred.h).atan();
    let v = k * diff * diff;
    // d atan(w/h) / dw = h / (w^2 + h^2); / dh = -w / (w^2 + h^2).
    let norm2 = pred.w * pred.w + pred.h * pred.h;
    let dv = [
        0.0,
        0.0,
        -2.0 * k * diff * pred.h / norm2,
        2.0 * k * diff * pred.w / norm2,
    ];
    // alpha v = v^2 / s with s = 1 - IoU + v: d(alpha v) = (2 v s dv - v^2 (dv - dIoU)) / s^2.
    let s_alpha = 1.0 - iou + v;
    let loss = 1.0 - iou + rho2 / c2 + if v > 0.0 { v * v / s_alpha } else { 0.0 };
    let mut grad = [0.0; 4];
    for i in 0..4 {
        let d_alpha_v = if v > 0.0 {
            (2.0 * v * s_alpha * dv[i] - v * v * (dv[i] - d_iou[i])) / (s_alpha * s_alpha)
        } else {
            0.0
        };
        grad[i] = -d_iou[i] + d_dist[i] + d_alpha_v;
    }
    (loss, grad, iou)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn identical_boxes_have_zero_loss_and_iou_one() {
        let b = CentreBox {
            x: 0.4,
            y: 0.5,
            w: 0.2,
            h: 0.1,
        };
        let (loss, grad, iou) = ciou_loss(&b, &b);
        assert!(
            loss.abs() < 1e-9 && (iou - 1.0).abs() < 1e-12,
            "{loss} {iou}"
        );
        assert!(grad.iter().all(|g| g.abs() < 1e-6), "{grad:?}");
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let mut rng = Rng::new(5);
        let mut checked = 0;
        while checked < 200 {
            let target = CentreBox {
                x: rng.range(0.2, 0.8),
                y: rng.range(0.2, 0.8),
                w: rng.range(0.05, 0.4),
                h: rng.range(0.05, 0.4),
            };
            let pred = CentreBox {
                x: target.x + rng.range(-0.3, 0.3),
                y: target.y + rng.range(-0.3, 0.3),
                w: target.w * rng.range(0.3, 3.0),
                h: target.h * rng.range(0.3, 3.0),
            };
            let (_, grad, _) = ciou_loss(&pred, &target);
            let h = 1e-6;
            let mut numeric = [0.0; 4];
            let mut kink = false;
            for (i, n) in numeric.iter_mut().enumerate() {
                let at = |delta: f64| {
                    let mut p = pred;
                    match i {
                        0 => p.x += delta,
                        1 => p.y += delta,
                        2 => p.w += delta,
                        _ => p.h += delta,
                    }
                    ciou_loss(&p, &target).0
                };
                let (up, mid, down) = (at(h), at(0.0), at(-h));
                // Skip points on an edge-crossing kink, where one-sided slopes differ.
                kink |= ((up - mid) - (mid - down)).abs() > 1e-9;
                *n = (up - down) / (2.0 * h);
            }
            if kink {
                continue;
            }
            for i in 0..4 {
                assert!(
                    (grad[i] - numeric[i]).abs() < 1e-5,
                    "{pred:?} {target:?}: {grad:?} vs {numeric:?}"
                );
            }
            checked += 1;
        }
    }
}
