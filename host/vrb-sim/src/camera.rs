//! Pinhole cameras: intrinsics from MuJoCo's vertical field of view, poses in
//! the OpenCV convention (x right, y down, z forward), and lifting a pixel with
//! its depth to a 3D point (and back).

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use vrb_robot::camera::Calibration;

/// Pinhole intrinsics (shared with the robot side).
pub use vrb_robot::camera::Intrinsics;

/// A camera's intrinsics and pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Intrinsics at the rendered size.
    pub intrinsics: Intrinsics,
    /// World (MuJoCo) from camera, camera axes in the OpenCV convention.
    pub world_from_camera: Isometry3<f64>,
}

/// MuJoCo cameras look along their -z with y up; OpenCV's along +z with y down.
fn opencv_from_mujoco() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0))
}

impl CameraInfo {
    /// From MuJoCo's camera position and row-major orientation matrix (`cam_xpos`, `cam_xmat`).
    pub fn from_mujoco(intrinsics: Intrinsics, pos: [f64; 3], xmat: [f64; 9]) -> Self {
        let r = Matrix3::from_row_slice(&xmat);
        let r = Rotation3::from_matrix(&r) * opencv_from_mujoco();
        Self {
            intrinsics,
            world_from_camera: Isometry3::from_parts(
                Translation3::new(pos[0], pos[1], pos[2]),
                UnitQuaternion::from_rotation_matrix(&r),
            ),
        }
    }

    /// The point in the camera frame (OpenCV axes) seen at pixel (u, v) with
    /// depth `z` (metres along the optical axis, as the renderer's depth map).
    pub fn lift_camera(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        let k = &self.intrinsics;
        Point3::new((u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z)
    }

    /// The world point seen at pixel (u, v) with depth `z`.
    pub fn lift(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        self.world_from_camera * self.lift_camera(u, v, z)
    }

    /// Pixel and depth of a world point; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64, f64)> {
        let c = self.world_from_camera.inverse_transform_point(p);
        if c.z <= 1e-9 {
            return None;
        }
        let k = &self.intrinsics;
        Some((k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy, c.z))
    }

    /// Whether a pixel lies inside the image.
    pub fn in_image(&self, u: f64, v: f64) -> bool {
        u >= 0.0
            && v >= 0.0
            && u < self.intrinsics.width as f64
            && v < self.intrinsics.height as f64
    }

    /// The calibration a real robot would have for this camera: intrinsics
    /// and the pose in the robot base frame (`world_from_base` is the
    /// robot's mounting); depth images as this crate writes them (mm).
    pub fn calibration(&self, world_from_base: &Isometry3<f64>) -> Calibration {
        Calibration {
            intrinsics: self.intrinsics,
            base_from_camera: world_from_base.inverse() * self.world_from_camera,
            depth_unit_m: 0.001,
        }
    }

    /// The camera's optical axis in the world.
    pub fn forward(&self) -> Vector3<f64> {
        self.world_from_camera.rotation * Vector3::z()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lift_and_project_are_inverse() {
        let k = Intrinsics::from_fovy(456, 256, 70.0);
        let cam = CameraInfo::from_mujoco(
            k,
            [0.1, -0.4, 2.3],
            [1.0, 0.0, 0.0, 0.0, 0.6, -0.8, 0.0, 0.8, 0.6],
        );
        for (u, v, z) in [(10.5, 20.5, 0.7), (228.0, 128.0, 1.3), (450.0, 250.0, 3.0)] {
            let p = cam.lift(u, v, z);
            let (u2, v2, z2) = cam.project(&p).unwrap();
            assert!((u - u2).abs() < 1e-9 && (v - v2).abs() < 1e-9 && (z - z2).abs() < 1e-9);
        }
    }

    #[test]
    fn the_centre_pixel_lies_on_the_optical_axis_and_mujoco_looks_along_minus_z() {
        let k = Intrinsics::from_fovy(100, 80, 45.0);
        // Identity MuJoCo orientation: the camera looks down the world -z.
        let cam = CameraInfo::from_mujoco(
            k,
            [0.0, 0.0, 2.0],
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        );
        let p = cam.lift(50.0, 40.0, 1.5);
        assert!((p - Point3::new(0.0, 0.0, 0.5)).norm() < 1e-12);
        // Image up (smaller v) is world +y, image right is world +x.
        let up = cam.lift(50.0, 0.0, 1.0);
        assert!(up.y > 0.0);
        let right = cam.lift(100.0, 40.0, 1.0);
        assert!(right.x > 0.0);
        // The top edge is at half the field of view.
        assert!(((up.y / 1.0).atan().to_degrees() - 22.5).abs() < 1e-9);
    }
}
