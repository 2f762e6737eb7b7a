//! What the servo loop and the oracles need of a scene, for planar photographs (the homography
//! renderer) and mesh scenes (the RGB-D rasterizer) alike: its camera, the view from any camera
//! pose, and the target the reference camera looks at.

use fusionservo_core::se3::check_rigid;
use fusionservo_core::{Mat3, Mat4, Vec3};
use fusionservo_render::{raster, Camera, MeshScene};
use fusionservo_vision::planar_scene::PlanarScene;

/// A scene the loop can servo in.
pub trait SceneView: Sync {
    /// Image width, px.
    fn width(&self) -> usize;
    /// Image height, px.
    fn height(&self) -> usize;
    /// Camera intrinsics `K`.
    fn k(&self) -> &Mat3;
    /// Renders the RGB view from camera pose `w_t_c` into `out` (`height×width×3`).
    fn render(&self, w_t_c: &Mat4, out: &mut [u8]) -> Result<(), String>;
    /// Renders the view and its depth (metres, NaN where nothing is seen) when the scene has
    /// depth; `Ok(false)` (nothing written to `depth`) when it has none.
    fn render_depth(&self, w_t_c: &Mat4, rgb: &mut [u8], depth: &mut [f32]) -> Result<bool, String>;
    /// Where the reference camera's optical axis meets the scene, and the unit normal of the
    /// virtual IBVS square placed there.
    fn target(&self) -> (Vec3, Vec3);
    /// `height·width·3`, the length of one RGB view.
    fn view_len(&self) -> usize {
        self.width() * self.height() * 3
    }
}

/// Where the reference camera's optical axis meets the scene plane (`PlanarScene::new` checked
/// that it does, in front of the camera).
pub fn optical_axis_on_plane(scene: &PlanarScene) -> Vec3 {
    let r = scene.reference_pose();
    let origin = Vec3::new(r[(0, 3)], r[(1, 3)], r[(2, 3)]);
    let axis = Vec3::new(r[(0, 2)], r[(1, 2)], r[(2, 2)]);
    let n = scene.normal_world();
    origin + axis * ((scene.distance_world() - n.dot(&origin)) / n.dot(&axis))
}

impl SceneView for PlanarScene {
    fn width(&self) -> usize {
        PlanarScene::width(self)
    }
    fn height(&self) -> usize {
        PlanarScene::height(self)
    }
    fn k(&self) -> &Mat3 {
        PlanarScene::k(self)
    }
    fn render(&self, w_t_c: &Mat4, out: &mut [u8]) -> Result<(), String> {
        PlanarScene::render(self, w_t_c, out).map_err(|e| e.to_string())
    }
    fn render_depth(&self, w_t_c: &Mat4, rgb: &mut [u8], _depth: &mut [f32]) -> Result<bool, String> {
        SceneView::render(self, w_t_c, rgb).map(|()| false)
    }
    fn target(&self) -> (Vec3, Vec3) {
        (optical_axis_on_plane(self), *self.normal_world())
    }
}

/// A mesh scene through one camera, with the reference pose its target is seen from.
pub struct MeshView {
    scene: MeshScene,
    camera: Camera,
    target: (Vec3, Vec3),
}

impl MeshView {
    /// The view of `scene` through `camera`; the IBVS target is where the optical axis of
    /// `reference_pose` (`wTc`) meets the nearest surface, fronto-parallel to that camera.
    /// Errors: a non-rigid pose, or a reference camera whose optical axis sees no surface.
    pub fn new(scene: MeshScene, camera: Camera, reference_pose: &Mat4) -> Result<MeshView, String> {
        check_rigid(reference_pose).map_err(|e| format!("reference pose: {e}"))?;
        let frame = raster::render(&scene, &camera, reference_pose).map_err(|e| format!("reference view: {e}"))?;
        // The pixel nearest the principal point.
        let (cu, cv) = (camera.k()[(0, 2)].round(), camera.k()[(1, 2)].round());
        let (u, v) = (cu.clamp(0.0, (camera.width() - 1) as f64) as usize, cv.clamp(0.0, (camera.height() - 1) as f64) as usize);
        let z = f64::from(frame.depth[v * camera.width() + u]);
        if !z.is_finite() {
            return Err(format!("the reference camera sees no surface at its principal point ({u}, {v})"));
        }
        let axis = Vec3::new(reference_pose[(0, 2)], reference_pose[(1, 2)], reference_pose[(2, 2)]);
        let origin = Vec3::new(reference_pose[(0, 3)], reference_pose[(1, 3)], reference_pose[(2, 3)]);
        Ok(MeshView { scene, camera, target: (origin + axis * z, -axis) })
    }

    /// The mesh scene.
    pub fn scene(&self) -> &MeshScene {
        &self.scene
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }
}

impl SceneView for MeshView {
    fn width(&self) -> usize {
        self.camera.width()
    }
    fn height(&self) -> usize {
        self.camera.height()
    }
    fn k(&self) -> &Mat3 {
        self.camera.k()
    }
    fn render(&self, w_t_c: &Mat4, out: &mut [u8]) -> Result<(), String> {
        raster::render_into(&self.scene, &self.camera, w_t_c, out, None, None).map_err(|e| e.to_string())
    }
    fn render_depth(&self, w_t_c: &Mat4, rgb: &mut [u8], depth: &mut [f32]) -> Result<bool, String> {
        raster::render_into(&self.scene, &self.camera, w_t_c, rgb, Some(depth), None).map_err(|e| e.to_string())?;
        Ok(true)
    }
    fn target(&self) -> (Vec3, Vec3) {
        self.target
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fusionservo_core::se3::pose_to_matrix;
    use fusionservo_core::Vec6;
    use fusionservo_render::{Mesh, SceneObject, Texture};
    use std::sync::Arc;

    #[test]
    fn square_centre_is_on_the_reference_optical_axis() {
        let (w, h) = (8usize, 6usize);
        let k = Mat3::new(40.0, 0.0, 3.5, 0.0, 40.0, 2.5, 0.0, 0.0, 1.0);
        // A reference camera tilted 0.3 rad from straight down, over the plane z = 0.1.
        let reference = pose_to_matrix(&Vec6::new(0.1, -0.2, 0.5, std::f64::consts::PI - 0.3, 0.0, 0.0));
        let scene = PlanarScene::new(vec![0; w * h * 3], w, h, k, reference, Vec3::z(), 0.1, [0; 3]).unwrap();
        let p = optical_axis_on_plane(&scene);
        assert_eq!(scene.target(), (p, Vec3::z()));
        assert!((p.z - 0.1).abs() < 1e-12);
        let along = p - Vec3::new(0.1, -0.2, 0.5);
        let axis = Vec3::new(reference[(0, 2)], reference[(1, 2)], reference[(2, 2)]);
        assert!(along.cross(&axis).norm() < 1e-12 && along.dot(&axis) > 0.0);
    }

    #[test]
    fn a_mesh_target_is_the_surface_on_the_reference_optical_axis() {
        // A floor quad at z = 0 seen from 0.5 m above, looking down.
        let quad = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]].map(|[x, y]| Vec3::new(x, y, 0.0));
        let mesh = Mesh::new(quad.to_vec(), vec![[0.0; 2]; 4], vec![[0, 1, 2], [0, 2, 3]], Texture::new(vec![5; 3], 1, 1).unwrap()).unwrap();
        let scene = MeshScene::new(vec![SceneObject { mesh: Arc::new(mesh), pose: Mat4::identity(), id: 1 }], [0; 3], 0.01, None).unwrap();
        let camera = Camera::new(Mat3::new(40.0, 0.0, 3.5, 0.0, 40.0, 2.5, 0.0, 0.0, 1.0), 8, 6).unwrap();
        let reference = pose_to_matrix(&Vec6::new(0.1, -0.2, 0.5, std::f64::consts::PI, 0.0, 0.0));
        let view = MeshView::new(scene.clone(), camera, &reference).unwrap();
        let (centre, normal) = view.target();
        // The principal point (3.5, 2.5) rounds to pixel (4, 3): half a pixel off the axis, same depth.
        assert!((centre - Vec3::new(0.1, -0.2, 0.0)).norm() < 1e-12 && (normal - Vec3::z()).norm() < 1e-12);
        let mut rgb = vec![0; view.view_len()];
        let mut depth = vec![0.0; 48];
        assert!(view.render_depth(&reference, &mut rgb, &mut depth).unwrap());
        assert!(depth.iter().all(|&z| (z - 0.5).abs() < 1e-6) && rgb.iter().all(|&c| c == 5));
        let away = pose_to_matrix(&Vec6::new(5.0, 0.0, 0.5, std::f64::consts::PI, 0.0, 0.0));
        assert!(MeshView::new(scene, camera, &away).err().is_some_and(|e| e.contains("sees no surface")));
    }
}
