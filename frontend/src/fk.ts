// Forward kinematics of the body description (the same as skeleton.fk in the back end): link
// frames in world coordinates from the root pose and the local joint rotations. Quaternions are
// x y z w. Writes into preallocated arrays (no allocation per frame).

export interface FkLink { parent: number; offset: [number, number, number] }

/** q = a * b (Hamilton product, x y z w), into out at o. */
function qmul(a: ArrayLike<number>, ao: number, b: ArrayLike<number>, bo: number, out: Float64Array, o: number) {
  const ax = a[ao], ay = a[ao + 1], az = a[ao + 2], aw = a[ao + 3];
  const bx = b[bo], by = b[bo + 1], bz = b[bo + 2], bw = b[bo + 3];
  out[o] = aw * bx + ax * bw + ay * bz - az * by;
  out[o + 1] = aw * by - ax * bz + ay * bw + az * bx;
  out[o + 2] = aw * bz + ax * by - ay * bx + az * bw;
  out[o + 3] = aw * bw - ax * bx - ay * by - az * bz;
}

/** v rotated by unit quaternion q (at qo), added to p (at po), into out at o. */
function rotAdd(q: Float64Array, qo: number, v: [number, number, number], p: Float64Array, po: number, out: Float64Array, o: number) {
  const x = q[qo], y = q[qo + 1], z = q[qo + 2], w = q[qo + 3];
  const tx = 2 * (y * v[2] - z * v[1]), ty = 2 * (z * v[0] - x * v[2]), tz = 2 * (x * v[1] - y * v[0]);
  out[o] = p[po] + v[0] + w * tx + (y * tz - z * ty);
  out[o + 1] = p[po + 1] + v[1] + w * ty + (z * tx - x * tz);
  out[o + 2] = p[po + 2] + v[2] + w * tz + (x * ty - y * tx);
}

/**
 * Link frames of frame f: pos (L*3), quat (L*4). rootPos (T*3), rootQuat (T*4), jointQuat
 * (T*Q*4) where joint i-1 rotates link i relative to its parent. Returns false when a
 * quaternion is degenerate.
 */
export function linkFrames(links: FkLink[], f: number, rootPos: ArrayLike<number>, rootQuat: ArrayLike<number>,
  jointQuat: ArrayLike<number>, Q: number, pos: Float64Array, quat: Float64Array, tmp: Float64Array): boolean {
  for (let i = 0; i < links.length; i++) {
    const par = links[i].parent;
    if (par < 0) {
      const n = Math.hypot(rootQuat[f * 4], rootQuat[f * 4 + 1], rootQuat[f * 4 + 2], rootQuat[f * 4 + 3]);
      if (!(n > 1e-9)) return false;
      for (let c = 0; c < 3; c++) pos[3 * i + c] = rootPos[f * 3 + c];
      for (let c = 0; c < 4; c++) quat[4 * i + c] = rootQuat[f * 4 + c] / n;
      continue;
    }
    const jo = (f * Q + (i - 1)) * 4;
    const n = Math.hypot(jointQuat[jo], jointQuat[jo + 1], jointQuat[jo + 2], jointQuat[jo + 3]);
    if (n > 1e-9) for (let c = 0; c < 4; c++) tmp[c] = jointQuat[jo + c] / n;
    else { tmp[0] = tmp[1] = tmp[2] = 0; tmp[3] = 1; }
    rotAdd(quat, 4 * par, links[i].offset, pos, 3 * par, pos, 3 * i);
    qmul(quat, 4 * par, tmp, 0, quat, 4 * i);
  }
  return true;
}

/** Whole-body centre of mass from link frames (body.com in the back end), into out at o. */
export function centreOfMass(massKg: ArrayLike<number>, comLocal: ArrayLike<number>, pos: Float64Array, quat: Float64Array,
  out: Float32Array, o: number): void {
  let m = 0, x = 0, y = 0, z = 0;
  const c = [0, 0, 0] as [number, number, number];
  const p = new Float64Array(3); // three numbers per call, not per frame of a loop that matters
  for (let i = 0; i < massKg.length; i++) {
    c[0] = comLocal[3 * i]; c[1] = comLocal[3 * i + 1]; c[2] = comLocal[3 * i + 2];
    rotAdd(quat, 4 * i, c, pos, 3 * i, p, 0);
    x += massKg[i] * p[0]; y += massKg[i] * p[1]; z += massKg[i] * p[2]; m += massKg[i];
  }
  out[o] = x / m; out[o + 1] = y / m; out[o + 2] = z / m;
}
