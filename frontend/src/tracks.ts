// One track (kinematic, physics, replay) as flat typed arrays over all frames of the project, so
// that windows streamed in fill their frames in place and drawing never allocates.
import { fetchArray, getJson, type ArrayRef } from './api';

export type TrackName = 'kinematic' | 'physics' | 'replay';
export interface Contact { body: string; other?: string; point: [number, number, number]; normal_force: number }

export class TrackData {
  readonly jointsWorld: Float32Array; // T*J*3, world (+y up)
  readonly rootPos: Float32Array; // T*3
  readonly rootQuat: Float32Array; // T*4, x y z w
  readonly jointQuat: Float32Array; // T*Q*4 local joint rotations, x y z w
  readonly com: Float32Array; // T*3
  readonly have: Uint8Array; // 1 where the frame is known
  hasPose = false; // rootPos/rootQuat/jointQuat filled (capsules can be drawn)
  contacts: (Contact[] | null)[];
  count = 0; // frames known
  version = 0; // bumps on every change (plots, 3d refresh)

  constructor(readonly T: number, readonly J: number, readonly Q: number) {
    this.jointsWorld = new Float32Array(T * J * 3);
    this.rootPos = new Float32Array(T * 3);
    this.rootQuat = new Float32Array(T * 4);
    this.jointQuat = new Float32Array(T * Q * 4);
    this.com = new Float32Array(T * 3);
    this.have = new Uint8Array(T);
    this.contacts = new Array(T).fill(null);
  }

  markFrames(first: number, n: number) {
    for (let k = 0; k < n; k++) {
      const f = first + k;
      if (f >= 0 && f < this.T && !this.have[f]) { this.have[f] = 1; this.count++; }
    }
    this.version++;
  }
}

/** Rotation vector (axis * angle) -> quaternion x y z w, written into out at o. */
export function rotvecToQuat(x: number, y: number, z: number, out: Float32Array, o: number) {
  const a = Math.hypot(x, y, z);
  if (a < 1e-12) { out[o] = x / 2; out[o + 1] = y / 2; out[o + 2] = z / 2; out[o + 3] = 1; return; }
  const s = Math.sin(a / 2) / a;
  out[o] = x * s; out[o + 1] = y * s; out[o + 2] = z * s; out[o + 3] = Math.cos(a / 2);
}

interface TrackListEntry { frames: [number, number]; n_frames: number; runs?: [number, number][]; arrays: Record<string, ArrayRef> }

/** The video frame of each row of a track listed as runs of consecutive frames (a video in pieces
 *  has several; older servers give only [first, last]). */
export function rowFrames(runs: [number, number][] | undefined, frames: [number, number], n: number): Int32Array {
  const out = new Int32Array(n);
  const rs = runs && runs.length ? runs : [[frames[0], frames[0] + n - 1] as [number, number]];
  let k = 0;
  for (const [a, b] of rs) for (let f = a; f <= b && k < n; f++) out[k++] = f;
  for (; k < n; k++) out[k] = (k ? out[k - 1] : frames[0] - 1) + 1;
  return out;
}

/** A whole track from P/tracks (its .bin arrays), placed at its frames in a T-frame TrackData.
 *  contacts: per row of the track (the result's `contacts`, in the order of its `frames`). */
export async function loadTrack(pid: string, name: TrackName, T: number, J: number, Q: number,
  contacts?: (Contact[] | null)[]): Promise<TrackData | null> {
  const list = await getJson<{ tracks: Record<string, TrackListEntry> }>(`/api/projects/${pid}/tracks`);
  const e = list.tracks[name];
  if (!e) return null;
  const n = e.n_frames;
  const rows = rowFrames(e.runs, e.frames, n);
  const want = ['joints_world', 'root_pos_world', 'root_quat_world', 'joint_rotvecs', 'com_world'].filter((k) => e.arrays[k]);
  const got = await Promise.all(want.map((k) => fetchArray(e.arrays[k])));
  const arr: Record<string, Float32Array> = {};
  want.forEach((k, i) => { arr[k] = got[i].data; });
  const jw = got[want.indexOf('joints_world')];
  const Jt = jw.shape[1];
  const t = new TrackData(T, Jt || J, Q);
  const pose = !!(arr.root_pos_world && arr.root_quat_world && arr.joint_rotvecs);
  const q = pose && n ? arr.joint_rotvecs.length / (n * 3) : 0;
  for (let r = 0; r < n; r++) {
    const f = rows[r];
    if (f < 0 || f >= T) continue;
    t.jointsWorld.set(arr.joints_world.subarray(r * t.J * 3, (r + 1) * t.J * 3), f * t.J * 3);
    if (arr.com_world) t.com.set(arr.com_world.subarray(r * 3, r * 3 + 3), f * 3);
    if (pose) {
      t.rootPos.set(arr.root_pos_world.subarray(r * 3, r * 3 + 3), f * 3);
      t.rootQuat.set(arr.root_quat_world.subarray(r * 4, r * 4 + 4), f * 4);
      const rv = arr.joint_rotvecs;
      for (let j = 0; j < Math.min(q, Q); j++) {
        const b = (r * q + j) * 3;
        rotvecToQuat(rv[b], rv[b + 1], rv[b + 2], t.jointQuat, (f * Q + j) * 4);
      }
    }
    if (contacts && r < contacts.length) t.contacts[f] = contacts[r];
    if (!t.have[f]) { t.have[f] = 1; t.count++; }
  }
  t.hasPose = pose;
  t.version++;
  return t;
}

/** Fill one streamed physics window (its kept frames) into a track. */
export async function fillWindow(t: TrackData, ev: { frames: [number, number]; arrays: Record<string, ArrayRef>; href: string }) {
  const [first, last] = ev.frames;
  const n = last - first + 1;
  const [jw, bp, bq, jq, doc] = await Promise.all([
    fetchArray(ev.arrays.joints_world), fetchArray(ev.arrays.base_pos), fetchArray(ev.arrays.base_quat),
    fetchArray(ev.arrays.joint_quat), getJson<{ contacts: Contact[][] }>(ev.href).catch(() => null),
  ]);
  const m = Math.min(n, t.T - first);
  const J = jw.shape[1];
  if (J === t.J) t.jointsWorld.set(jw.data.subarray(0, m * J * 3), first * J * 3);
  t.rootPos.set(bp.data.subarray(0, m * 3), first * 3);
  t.rootQuat.set(bq.data.subarray(0, m * 4), first * 4);
  const q = jq.shape[1];
  if (q === t.Q) t.jointQuat.set(jq.data.subarray(0, m * q * 4), first * q * 4);
  t.hasPose = q === t.Q;
  if (doc?.contacts) doc.contacts.forEach((c, k) => { if (first + k < t.T) t.contacts[first + k] = c; });
  t.markFrames(first, m);
}
