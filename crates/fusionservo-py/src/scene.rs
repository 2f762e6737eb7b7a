//! The planar scene as a Python object: `_core.Scene`, built and validated once, then passed to
//! the renderer and the servo loop (a dict of the same six parts is accepted as well and built on
//! each call).

use crate::convert::{array, contiguous, dict, item, mat4, value_error};
use fusionservo_core::{Mat3, Vec3};
use crate::render::MeshView;
use fusionservo_sim::scene_view::SceneView;
use fusionservo_vision::planar_scene::PlanarScene;
use numpy::ndarray::{Array1, Array2, Array3, Ix1, Ix2, Ix3};
use numpy::{IntoPyArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyTuple;

/// The six parts of a scene, by name, in the order `Scene(...)` takes them.
const PARTS: [&str; 6] = ["image", "k", "reference_pose", "normal_world", "distance_world", "fill"];

/// A planar scene (seed 000 §3): a reference RGB image seen by a camera with intrinsics `k`
/// (3×3) at the world pose `reference_pose` (4×4 `wTc`), the plane `normal_worldᵀX =
/// distance_world`, and the colour `fill` of pixels that see no part of the reference.
#[pyclass(frozen, module = "fusionservo._core")]
pub struct Scene {
    pub inner: PlanarScene,
}

/// Three values of a 1-D array.
fn three<T: Copy>(values: &[T], name: &str) -> PyResult<[T; 3]> {
    <[T; 3]>::try_from(values).map_err(|_| value_error(format!("scene {name} must have 3 values, got {}", values.len())))
}

fn build(
    image: &Bound<'_, PyAny>,
    k: &Bound<'_, PyAny>,
    reference_pose: &Bound<'_, PyAny>,
    normal_world: &Bound<'_, PyAny>,
    distance_world: f64,
    fill: &Bound<'_, PyAny>,
) -> PyResult<PlanarScene> {
    let image = array::<u8, Ix3>(image, "scene image")?;
    let k = array::<f64, Ix2>(k, "scene k")?;
    let pose = array::<f64, Ix2>(reference_pose, "scene reference_pose")?;
    let normal = array::<f64, Ix1>(normal_world, "scene normal_world")?;
    let fill = array::<u8, Ix1>(fill, "scene fill")?;
    let shape = image.shape();
    if shape[2] != 3 {
        return Err(value_error(format!("scene image must be H×W×3 RGB, got shape {shape:?}")));
    }
    if k.shape() != [3, 3] {
        return Err(value_error(format!("scene k must be 3×3, got shape {:?}", k.shape())));
    }
    PlanarScene::new(
        contiguous(&image, "scene image")?.to_vec(),
        shape[1],
        shape[0],
        Mat3::from_row_slice(contiguous(&k, "scene k")?),
        mat4(&pose, "scene reference_pose")?,
        Vec3::from(three(contiguous(&normal, "normal_world")?, "normal_world")?),
        distance_world,
        three(contiguous(&fill, "fill")?, "fill")?,
    )
    .map_err(value_error)
}

#[pymethods]
impl Scene {
    #[new]
    fn new(
        image: &Bound<'_, PyAny>,
        k: &Bound<'_, PyAny>,
        reference_pose: &Bound<'_, PyAny>,
        normal_world: &Bound<'_, PyAny>,
        distance_world: f64,
        fill: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        Ok(Scene { inner: build(image, k, reference_pose, normal_world, distance_world, fill)? })
    }

    /// Image height, px.
    #[getter]
    fn height(&self) -> usize {
        self.inner.height()
    }

    /// Image width, px.
    #[getter]
    fn width(&self) -> usize {
        self.inner.width()
    }

    /// Pickles as its six parts, so a scene travels to worker processes.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let s = &slf.get().inner;
        let (h, w) = (s.height(), s.width());
        let image = Array3::from_shape_vec((h, w, 3), s.reference().to_vec()).map_err(value_error)?.into_pyarray(py);
        let k = Array2::from_shape_vec((3, 3), s.k().transpose().as_slice().to_vec()).map_err(value_error)?.into_pyarray(py);
        let pose = s.reference_pose().transpose().as_slice().to_vec();
        let pose = Array2::from_shape_vec((4, 4), pose).map_err(value_error)?.into_pyarray(py);
        let normal = Array1::from_vec(s.normal_world().as_slice().to_vec()).into_pyarray(py);
        let fill = Array1::from_vec(s.fill().to_vec()).into_pyarray(py);
        let args = PyTuple::new(py, [image.into_any(), k.into_any(), pose.into_any(), normal.into_any(), s.distance_world().into_pyobject(py)?.into_any(), fill.into_any()])?;
        Ok((slf.get_type().into_any(), args))
    }
}

/// A scene argument: a `Scene` handle, a dict of its six parts built for this call, or a
/// `MeshView` handle (a mesh scene through its camera).
pub enum SceneArg<'py> {
    Handle(Bound<'py, Scene>),
    Built(Box<PlanarScene>),
    Mesh(Bound<'py, MeshView>),
}

impl<'py> SceneArg<'py> {
    /// `obj` as a scene; anything else is a `ValueError`.
    pub fn new(obj: &Bound<'py, PyAny>) -> PyResult<Self> {
        if let Ok(handle) = obj.cast::<Scene>() {
            return Ok(SceneArg::Handle(handle.clone()));
        }
        if let Ok(handle) = obj.cast::<MeshView>() {
            return Ok(SceneArg::Mesh(handle.clone()));
        }
        let d = dict(obj, "scene", &PARTS)?;
        let part = |key: &str| {
            d.get_item(key)?.ok_or_else(|| value_error(format!("scene lacks '{key}'; expected a Scene or a dict with keys {PARTS:?}")))
        };
        let distance: f64 = item(d, "scene", "distance_world", "a number")?
            .ok_or_else(|| value_error(format!("scene lacks 'distance_world'; expected a Scene or a dict with keys {PARTS:?}")))?;
        let scene = build(&part("image")?, &part("k")?, &part("reference_pose")?, &part("normal_world")?, distance, &part("fill")?)?;
        Ok(SceneArg::Built(Box::new(scene)))
    }

    /// The planar scene, or a `ValueError` for a mesh scene (`what` names the caller).
    pub fn planar(&self, what: &str) -> PyResult<&PlanarScene> {
        match self {
            SceneArg::Handle(h) => Ok(&h.get().inner),
            SceneArg::Built(s) => Ok(s),
            SceneArg::Mesh(_) => Err(value_error(format!("{what} takes a planar Scene; render a mesh scene with render_mesh"))),
        }
    }

    /// The scene as the servo loop sees it, planar or mesh.
    pub fn view(&self) -> &dyn SceneView {
        match self {
            SceneArg::Handle(h) => &h.get().inner,
            SceneArg::Built(s) => s.as_ref(),
            SceneArg::Mesh(m) => &m.get().inner,
        }
    }
}
