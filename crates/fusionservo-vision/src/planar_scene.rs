//! A textured plane seen by a reference camera, rendered from any camera pose (seed 000 §3):
//! the one renderer of the dataset generator and the closed loop.

use fusionservo_core::homography::homography_between_poses;
use fusionservo_core::se3::{rotation, translation};
use fusionservo_core::{Mat3, Mat4, Vec3};

use crate::warp::{check_image, warp_batch, warp_homography, WarpError};

/// A textured plane seen by a reference camera, rendered from any camera pose (seed 000 §3).
///
/// The plane is `n_wᵀX = d_w` in world coordinates; the reference image is the view of camera
/// `reference_pose` (`wTc`, OpenCV camera frame) with intrinsics `k`. A view from pose `wTc`
/// warps the reference with `homography_between_poses(k, reference_pose, wTc, n_w, d_w)`
/// (eqs. 3–5) and fills pixels that see no part of the reference with `fill`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarScene {
    reference: Vec<u8>,
    width: usize,
    height: usize,
    k: Mat3,
    reference_pose: Mat4,
    normal_world: Vec3,
    distance_world: f64,
    fill: [u8; 3],
}

impl PlanarScene {
    /// Validates and builds a scene: `reference` is `height×width×3` RGB, `k` finite and
    /// invertible, `reference_pose` rigid, `normal_world` a unit vector, and the reference
    /// camera's optical axis meets the plane in front of it.
    #[allow(clippy::too_many_arguments)] // the scene's eight parts, each validated here
    pub fn new(
        reference: Vec<u8>,
        width: usize,
        height: usize,
        k: Mat3,
        reference_pose: Mat4,
        normal_world: Vec3,
        distance_world: f64,
        fill: [u8; 3],
    ) -> Result<Self, WarpError> {
        check_image("reference", reference.len(), width, height)?;
        let scene = PlanarScene { reference, width, height, k, reference_pose, normal_world, distance_world, fill };
        // The identity homography exercises every geometric check of eqs. 3–5 (K, pose, plane).
        scene.homography(&reference_pose)?;
        scene.check_sees_plane(&reference_pose, "the reference camera")?;
        Ok(scene)
    }

    /// The reference image, `height×width×3` RGB.
    pub fn reference(&self) -> &[u8] {
        &self.reference
    }

    /// Image width in pixels (of the reference and of every view).
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height in pixels (of the reference and of every view).
    pub fn height(&self) -> usize {
        self.height
    }

    /// Camera intrinsics `K`.
    pub fn k(&self) -> &Mat3 {
        &self.k
    }

    /// World pose `wTc` of the reference camera.
    pub fn reference_pose(&self) -> &Mat4 {
        &self.reference_pose
    }

    /// Unit normal `n_w` of the plane `n_wᵀX = d_w`.
    pub fn normal_world(&self) -> &Vec3 {
        &self.normal_world
    }

    /// Offset `d_w` of the plane `n_wᵀX = d_w`.
    pub fn distance_world(&self) -> f64 {
        self.distance_world
    }

    /// Colour of the pixels that see no part of the reference.
    pub fn fill(&self) -> [u8; 3] {
        self.fill
    }

    /// Bytes of one view, `height·width·3`.
    pub fn view_len(&self) -> usize {
        self.width * self.height * 3
    }

    /// The homography from reference pixels to the pixels of camera `w_t_c` (seed 000 eq. 5).
    pub fn homography(&self, w_t_c: &Mat4) -> Result<Mat3, WarpError> {
        Ok(homography_between_poses(&self.k, &self.reference_pose, w_t_c, &self.normal_world, self.distance_world)?)
    }

    /// Renders the view of camera `w_t_c` into `out` (`height×width×3`).
    ///
    /// Errors when the pose is not rigid, or the camera does not look at the plane's textured
    /// side (its optical axis must meet the plane in front of it, from the reference's side).
    pub fn render(&self, w_t_c: &Mat4, out: &mut [u8]) -> Result<(), WarpError> {
        let h = self.homography(w_t_c)?;
        self.check_sees_plane(w_t_c, "the camera")?;
        warp_homography(&self.reference, self.width, self.height, &h, out, self.width, self.height, self.fill)
    }

    /// Renders one view per pose into `out` (`N×height×width×3`), in parallel; view `i` equals
    /// [`PlanarScene::render`] of `poses[i]`. Every pose is checked first; an error names the
    /// first bad one.
    pub fn render_batch(&self, poses: &[Mat4], out: &mut [u8]) -> Result<(), WarpError> {
        let homographies = poses
            .iter()
            .enumerate()
            .map(|(i, pose)| {
                let h = self.homography(pose).map_err(|e| e.context(&format!("pose {i}")))?;
                self.check_sees_plane(pose, &format!("camera {i}"))?;
                Ok(h)
            })
            .collect::<Result<Vec<_>, WarpError>>()?;
        warp_batch(&self.reference, self.width, self.height, &homographies, out, self.fill)
    }

    /// Checks that camera `w_t_c` is on the reference camera's side of the plane and that its
    /// optical axis meets the plane in front of it.
    fn check_sees_plane(&self, w_t_c: &Mat4, who: &str) -> Result<(), WarpError> {
        let n = &self.normal_world;
        let side = |t: &Mat4| self.distance_world - n.dot(&translation(t));
        let (s_ref, s) = (side(&self.reference_pose), side(w_t_c));
        // Axis point p + λa meets the plane at λ = s / (n·a): in front when λ > 0.
        let along_axis = n.dot(&rotation(w_t_c).column(2).into_owned());
        if !(s * s_ref > 0.0 && s * along_axis > 0.0) {
            let p = translation(w_t_c);
            return Err(WarpError::InvalidArgument(format!(
                "{who} at ({:.4}, {:.4}, {:.4}) does not look at the plane n·X = {} with n = ({:.4}, {:.4}, {:.4}): \
                 its optical axis must meet the plane in front of it, on the reference camera's side",
                p.x, p.y, p.z, self.distance_world, n.x, n.y, n.z
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fusionservo_core::homography::plane_in_camera;
    use fusionservo_core::se3::pose_to_matrix;
    use fusionservo_core::{GeometryError, Vec6};
    use crate::test_images::{noise, FILL};


    /// 96×80 view of the table plane z = 0, from 0.75 m above, looking down.
    fn camera(delta: [f64; 6]) -> Mat4 {
        pose_to_matrix(&(Vec6::new(0.0, 0.0, 0.75, std::f64::consts::PI, 0.0, 0.0) + Vec6::from(delta)))
    }

    fn k() -> Mat3 {
        Mat3::new(100.0, 0.0, 47.5, 0.0, 100.0, 39.5, 0.0, 0.0, 1.0)
    }

    fn scene(reference: Vec<u8>) -> PlanarScene {
        PlanarScene::new(reference, 96, 80, k(), camera([0.0; 6]), Vec3::z(), 0.0, FILL).unwrap()
    }

    #[test]
    fn scene_at_the_reference_pose_reproduces_the_reference() {
        let s = scene(noise(96, 80, 7));
        let mut out = vec![0; s.view_len()];
        s.render(s.reference_pose(), &mut out).unwrap();
        assert_eq!(out, s.reference());
    }

    #[test]
    fn scene_point_lands_where_k_projects_it() {
        let (u1, v1) = (40usize, 30usize);
        let mut reference = vec![0u8; 96 * 80 * 3];
        reference[(v1 * 96 + u1) * 3..(v1 * 96 + u1) * 3 + 3].copy_from_slice(&[255; 3]);
        let s = scene(reference);
        // Back-project the bright pixel onto the plane, then project it into each camera.
        let (n1, d1) = plane_in_camera(s.reference_pose(), s.normal_world(), 0.0).unwrap();
        let ray = k().try_inverse().unwrap() * Vec3::new(u1 as f64, v1 as f64, 1.0);
        let x_world = (s.reference_pose() * (ray * (d1 / n1.dot(&ray))).push(1.0)).xyz();
        for delta in [[0.02, -0.01, 0.05, 0.03, -0.02, 0.1], [-0.03, 0.02, -0.1, -0.05, 0.04, -0.2]] {
            let pose = camera(delta);
            let q = k() * (pose.try_inverse().unwrap() * x_world.push(1.0)).xyz();
            let (u2, v2) = (q.x / q.z, q.y / q.z);
            let mut out = vec![0; s.view_len()];
            s.render(&pose, &mut out).unwrap();
            let brightest = (0..96 * 80).max_by_key(|&i| out[3 * i]).unwrap();
            let (bx, by) = ((brightest % 96) as f64, (brightest / 96) as f64);
            assert!(out[3 * brightest] > 0 && (bx - u2).abs() <= 1.0 && (by - v2).abs() <= 1.0,
                "brightest pixel ({bx}, {by}), K projects the point to ({u2:.2}, {v2:.2})");
        }
    }

    #[test]
    fn scene_batch_equals_one_by_one() {
        let s = scene(noise(96, 80, 8));
        let poses: Vec<Mat4> = (0..4).map(|i| camera(std::array::from_fn(|j| 0.03 * ((i * 6 + j) as f64).cos()))).collect();
        let mut batch = vec![0; poses.len() * s.view_len()];
        s.render_batch(&poses, &mut batch).unwrap();
        for (pose, view) in poses.iter().zip(batch.chunks_exact(s.view_len())) {
            let mut out = vec![0; s.view_len()];
            s.render(pose, &mut out).unwrap();
            assert_eq!(view, out);
        }
    }

    #[test]
    fn scene_rejects_bad_geometry() {
        let new = |k: Mat3, pose: Mat4, n: Vec3| PlanarScene::new(noise(96, 80, 9), 96, 80, k, pose, n, 0.0, FILL);
        assert!(new(Mat3::zeros(), camera([0.0; 6]), Vec3::z()).unwrap_err().to_string().contains("intrinsics K"));
        assert!(new(k(), camera([0.0; 6]), Vec3::z() * 2.0).unwrap_err().to_string().contains("unit vector"));
        let looking_up = pose_to_matrix(&Vec6::new(0.0, 0.0, 0.75, 0.0, 0.0, 0.0));
        let e = new(k(), looking_up, Vec3::z()).unwrap_err().to_string();
        assert!(e.starts_with("the reference camera at (0.0000, 0.0000, 0.7500) does not look at the plane"), "{e}");
        let e = PlanarScene::new(vec![0; 10], 96, 80, k(), camera([0.0; 6]), Vec3::z(), 0.0, FILL).unwrap_err();
        assert!(matches!(e, WarpError::InvalidImage(_)));

        let s = scene(noise(96, 80, 10));
        let mut out = vec![0; 2 * s.view_len()];
        let below = pose_to_matrix(&Vec6::new(0.0, 0.0, -0.5, 0.0, 0.0, 0.0));
        let e = s.render(&below, &mut out[..s.view_len()]).unwrap_err().to_string();
        assert!(e.contains("on the reference camera's side"), "{e}");
        let e = s.render_batch(&[camera([0.0; 6]), below], &mut out).unwrap_err().to_string();
        assert!(e.starts_with("camera 1 at"), "{e}");
        let mut sheared = camera([0.0; 6]);
        sheared[(0, 1)] = 0.3;
        let e = s.render_batch(&[sheared, below], &mut out).unwrap_err();
        assert!(matches!(&e, WarpError::Geometry(GeometryError::NotRigid(m)) if m.starts_with("pose 0: ")), "{e}");
    }
}
