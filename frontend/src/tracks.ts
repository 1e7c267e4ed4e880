// One track (kinematic, physics, replay) as flat typed arrays over all frames of the project, so
// that windows streamed in fill their frames in place and drawing never allocates.
import { fetchArray, getJson, ArrayRef } from './api';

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

interface TrackListEntry { frames: [number, number]; n_frames: number; arrays: Record<string, ArrayRef> }

/** A whole track from P/tracks (its .bin arrays), placed at its frames in a T-frame TrackData. */
export async function loadTrack(pid: string, name: TrackName, T: number, J: number, Q: number,
  contacts?: (Contact[] | null)[], contactsFirst = 0): Promise<TrackData | null> {
  const list = await getJson<{ tracks: Record<string, TrackListEntry> }>(`/api/projects/${pid}/tracks`);
  const e = list.tracks[name];
  if (!e) return null;
  const first = e.frames[0];
  const n = e.n_frames;
  const want = ['joints_world', 'root_pos_world', 'root_quat_world', 'joint_rotvecs', 'com_world'].filter((k) => e.arrays[k]);
  const got = await Promise.all(want.map((k) => fetchArray(e.arrays[k])));
  const arr: Record<string, Float32Array> = {};
  want.forEach((k, i) => { arr[k] = got[i].data; });
  const jw = got[want.indexOf('joints_world')];
  const Jt = jw.shape[1];
  const t = new TrackData(T, Jt || J, Q);
  n && t.jointsWorld.set(arr.joints_world.subarray(0, Math.min(n, T - first) * t.J * 3), first * t.J * 3);
  if (arr.com_world) t.com.set(arr.com_world.subarray(0, Math.min(n, T - first) * 3), first * 3);
  if (arr.root_pos_world && arr.root_quat_world && arr.joint_rotvecs) {
    const m = Math.min(n, T - first);
    t.rootPos.set(arr.root_pos_world.subarray(0, m * 3), first * 3);
    t.rootQuat.set(arr.root_quat_world.subarray(0, m * 4), first * 4);
    const rv = arr.joint_rotvecs;
    const q = rv.length / (n * 3);
    for (let f = 0; f < m; f++) for (let j = 0; j < Math.min(q, Q); j++) {
      const b = (f * q + j) * 3;
      rotvecToQuat(rv[b], rv[b + 1], rv[b + 2], t.jointQuat, ((first + f) * Q + j) * 4);
    }
    t.hasPose = true;
  }
  if (contacts) contacts.forEach((c, k) => { const f = contactsFirst + k; if (f < T) t.contacts[f] = c; });
  t.markFrames(first, Math.min(n, T - first));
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
