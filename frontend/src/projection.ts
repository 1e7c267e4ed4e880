// Pinhole projection (the same as backend/physmotion/physics/losses.py `project`) and the mapping from
// video pixels to the overlay canvas (object-fit: contain, i.e. letterboxing).

export interface Intrinsics { fx: number; fy: number; cx: number; cy: number }

/** Camera-frame point (OpenCV axes, metres) -> pixel. z is clamped at 1 mm like the back end. */
export function projectCam(x: number, y: number, z: number, cam: Intrinsics, out: Float64Array | number[], o = 0): void {
  const zz = Math.max(z, 1e-3);
  out[o] = (cam.fx * x) / zz + cam.cx;
  out[o + 1] = (cam.fy * y) / zz + cam.cy;
}

/** (N*3) camera points -> (N*2) pixels, into `out` (no allocation). */
export function projectMany(pc: ArrayLike<number>, n: number, cam: Intrinsics, out: Float64Array, pcOffset = 0): void {
  for (let i = 0; i < n; i++) {
    const b = pcOffset + 3 * i;
    projectCam(pc[b], pc[b + 1], pc[b + 2], cam, out, 2 * i);
  }
}

/** 4x4 row-major (nested) rigid transform applied to a point: T @ [x y z 1]. */
export function transformPoint(T: number[][], x: number, y: number, z: number, out: Float64Array | number[], o = 0): void {
  out[o] = T[0][0] * x + T[0][1] * y + T[0][2] * z + T[0][3];
  out[o + 1] = T[1][0] * x + T[1][1] * y + T[1][2] * z + T[1][3];
  out[o + 2] = T[2][0] * x + T[2][1] * y + T[2][2] * z + T[2][3];
}

/** Inverse of a rigid 4x4 [R t; 0 1]. */
export function invertRigid(T: number[][]): number[][] {
  const R = [0, 1, 2].map((i) => [0, 1, 2].map((j) => T[j][i]));
  const t = [0, 1, 2].map((i) => -(R[i][0] * T[0][3] + R[i][1] * T[1][3] + R[i][2] * T[2][3]));
  return [[...R[0], t[0]], [...R[1], t[1]], [...R[2], t[2]], [0, 0, 0, 1]];
}

export interface Letterbox { scale: number; offsetX: number; offsetY: number; width: number; height: number }

/** Where a video of videoW x videoH lands inside a box of boxW x boxH with object-fit: contain. */
export function letterbox(videoW: number, videoH: number, boxW: number, boxH: number): Letterbox {
  if (!(videoW > 0 && videoH > 0 && boxW > 0 && boxH > 0)) return { scale: 1, offsetX: 0, offsetY: 0, width: 0, height: 0 };
  const scale = Math.min(boxW / videoW, boxH / videoH);
  const width = videoW * scale, height = videoH * scale;
  return { scale, offsetX: (boxW - width) / 2, offsetY: (boxH - height) / 2, width, height };
}

/** A click at (px, py), in CSS pixels from the top-left corner of a boxW x boxH element showing a
 *  videoW x videoH video scaled to fit (object-fit: contain), -> the pixel of the video under it:
 *  integers with 0 <= x < videoW and 0 <= y < videoH, as a detect job's subject needs. null where
 *  the click is not on the picture (on the letterbox's bars, outside the box, or no size known). */
export function clickToVideo(px: number, py: number, boxW: number, boxH: number, videoW: number, videoH: number): { x: number; y: number } | null {
  const lb = letterbox(videoW, videoH, boxW, boxH);
  if (!(lb.width > 0 && lb.height > 0)) return null;
  const x = (px - lb.offsetX) / lb.scale, y = (py - lb.offsetY) / lb.scale;
  if (!(x >= 0 && y >= 0 && x < videoW && y < videoH)) return null;
  return { x: Math.min(videoW - 1, Math.round(x)), y: Math.min(videoH - 1, Math.round(y)) };
}

/** Video pixel -> canvas pixel under a letterbox. */
export function videoToCanvas(lb: Letterbox, x: number, y: number, out: Float64Array | number[], o = 0): void {
  out[o] = lb.offsetX + x * lb.scale;
  out[o + 1] = lb.offsetY + y * lb.scale;
}
