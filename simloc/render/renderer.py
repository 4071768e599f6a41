"""pyrender wrapper: one OffscreenRenderer per process, one merged scene mesh, FLAT shading.

`Renderer.render(T_world_cam, K)` returns RGB, ideal depth (z along the optical axis, metres,
0 where nothing is hit) and per-pixel material flags. Poses are OpenCV camera-to-world; the
conversion to pyrender's OpenGL camera is `simloc.geometry.opencv_to_opengl`.

Import this module only in processes that render (render workers). Where torch must live in
the same process, import torch first (triton's LLVM and Mesa's llvmpipe crashed when OpenGL came first).
"""

from __future__ import annotations

import cv2
import numpy as np

from simloc.geometry import opencv_to_opengl
from simloc.render.gl import configure_gl, gl_error
from simloc.scene.build import SceneGeometry, alpha_to_flags

# the flag bits of every 8-bit alpha value: one table look-up per pixel instead of float arithmetic
_ALPHA_FLAGS = alpha_to_flags(np.arange(256, dtype=np.uint8))


def _disable_multisampling(pyrender, GL) -> None:
    """pyrender renders offscreen framebuffers (EGL) with 4x MSAA, whose resolved depth is a
    sample's depth, not the pixel centre's: millimetres off on slanted surfaces. Asking for 0
    samples makes its 'multisample' buffers ordinary ones, so EGL depth is exact like OSMesa's."""
    mod = pyrender.renderer
    if getattr(mod, "_simloc_no_msaa", False):
        return

    def storage(target, samples, fmt, width, height):
        GL.glRenderbufferStorageMultisample(target, 0, fmt, width, height)

    mod.glRenderbufferStorageMultisample = storage
    mod._simloc_no_msaa = True


def linear_depth(buf, height: int, width: int, znear: float, zfar: float) -> np.ndarray:
    """(H, W) float32 metres along the optical axis, 0 where nothing was hit, from a glReadPixels
    GL_DEPTH_COMPONENT/GL_FLOAT buffer (rows bottom to top). The same float32 operations as
    pyrender's `read_depth_buf`, so the same bits, on the whole image at once instead of through
    boolean-mask indexing (about 3x faster)."""
    f32 = np.float32
    raw = cv2.flip(np.frombuffer(buf, np.float32).reshape(height, width), 0)
    far = raw == f32(1.0)
    ndc = raw  # 2 d - 1, then 2 n f / (f + n - ndc (f - n)), in place
    ndc *= f32(2.0)
    ndc -= f32(1.0)
    ndc *= f32(zfar - znear)
    np.subtract(f32(zfar + znear), ndc, out=ndc)
    np.divide(f32(2.0 * znear * zfar), ndc, out=ndc)
    np.copyto(ndc, f32(0.0), where=far)
    return ndc


class Renderer:
    """Renders one scene from arbitrary poses at a fixed resolution."""

    def __init__(self, geometry: SceneGeometry, width: int = 640, height: int = 480,
                 gl: str | None = None, znear: float = 0.05, zfar: float = 50.0):
        self.platform = configure_gl(gl)
        try:
            import pyrender
            from OpenGL import GL
        except Exception as e:  # ImportError, or OSError from a missing libOSMesa.so
            raise gl_error(self.platform, e) from None
        self._pyrender, self._GL = pyrender, GL
        _disable_multisampling(pyrender, GL)
        self.width, self.height = int(width), int(height)
        self.znear, self.zfar = znear, zfar
        tex = pyrender.Texture(
            source=geometry.atlas, source_channels="RGB",
            sampler=pyrender.Sampler(magFilter=GL.GL_LINEAR, minFilter=GL.GL_LINEAR_MIPMAP_LINEAR),
        )
        material = pyrender.MetallicRoughnessMaterial(
            baseColorTexture=tex, baseColorFactor=[1.0, 1.0, 1.0, 1.0], alphaMode="OPAQUE",
            doubleSided=geometry.double_sided,
        )
        prim = pyrender.Primitive(
            positions=geometry.positions, indices=geometry.indices, texcoord_0=geometry.uv,
            color_0=geometry.colors, material=material,
        )
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[1.0, 1.0, 1.0])
        self.scene.add(pyrender.Mesh([prim]))
        self._camera = pyrender.IntrinsicsCamera(585.0, 585.0, 320.0, 240.0, znear=znear, zfar=zfar)
        self._cam_node = self.scene.add(self._camera, pose=np.eye(4))
        try:
            self._r = pyrender.OffscreenRenderer(self.width, self.height)
        except Exception as e:
            raise gl_error(self.platform, e) from None

    def render(self, T_world_cam: np.ndarray, K: np.ndarray, depth_only: bool = False):
        """Render one view.

        T_world_cam: (4, 4) OpenCV camera-to-world; K: (3, 3) intrinsics in pixels.
        Returns (rgb (H, W, 3) uint8, depth (H, W) float32 metres, flags (H, W) uint8);
        rgb and flags are None when depth_only.
        """
        cam = self._camera
        cam.fx, cam.fy, cam.cx, cam.cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        self.scene.set_pose(self._cam_node, opencv_to_opengl(T_world_cam))
        pr, GL = self._pyrender, self._GL
        flags = pr.RenderFlags.FLAT | (pr.RenderFlags.DEPTH_ONLY if depth_only else 0)
        r = self._r
        # OSMesa has no framebuffer objects, so pyrender reads RGB only; we read RGBA ourselves
        # to get the alpha channel that carries the material flags.
        r._platform.make_current()
        try:
            r._renderer.viewport_width, r._renderer.viewport_height = self.width, self.height
            if r._platform.supports_framebuffers():
                out = r._renderer.render(self.scene, flags | pr.RenderFlags.OFFSCREEN | pr.RenderFlags.RGBA)
                if depth_only:
                    return None, out.astype(np.float32), None
                rgba, depth = out
            else:
                r._renderer.render(self.scene, flags)
                GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, 0)
                GL.glReadBuffer(GL.GL_FRONT)
                buf = GL.glReadPixels(0, 0, self.width, self.height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
                depth = linear_depth(buf, self.height, self.width, self.znear, self.zfar)
                if depth_only:
                    return None, depth, None
                buf = GL.glReadPixels(0, 0, self.width, self.height, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE)
                rgba = cv2.flip(np.frombuffer(buf, np.uint8).reshape(self.height, self.width, 4), 0)  # GL rows run up
        finally:
            r._platform.make_uncurrent()
        rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
        return rgb, depth.astype(np.float32, copy=False), cv2.LUT(cv2.extractChannel(rgba, 3), _ALPHA_FLAGS)

    def close(self) -> None:
        if getattr(self, "_r", None) is not None:
            self._r.delete()
            self._r = None
