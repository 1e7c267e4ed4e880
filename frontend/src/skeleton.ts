// The body and landmark layouts, read from shared/skeleton.json (never restated here).
import skeletonJson from '@shared/skeleton.json';

type Layouts = Record<string, [string, string | null][]>;
const sk = skeletonJson as unknown as {
  result_joints: string[];
  foot_points: { left: string[]; right: string[] };
  layouts: Layouts & { doc?: string };
  skeleton_edges: { edges: [string, string][] };
  links: { name: string; parent: string | null }[];
};

export const RESULT_JOINTS: string[] = sk.result_joints;
export const EDGE_NAMES: [string, string][] = sk.skeleton_edges.edges;
export const LINK_NAMES: string[] = sk.links.map((l) => l.name);

/** Names of the body points each keypoint of a layout observes (null: unused). */
export function layoutPoints(layout: string): (string | null)[] {
  const l = (sk.layouts as Layouts)[layout];
  if (!Array.isArray(l)) throw new Error(`unknown keypoint layout ${layout}; expected one of ${layoutNames().join(', ')}`);
  return l.map(([, point]) => point);
}

export function layoutNames(): string[] {
  return Object.keys(sk.layouts).filter((k) => k !== 'doc');
}

/** Index pairs into `names` for the skeleton edges whose both ends are present. */
export function edgesFor(names: (string | null)[]): [number, number][] {
  const idx = new Map<string, number>();
  names.forEach((n, i) => { if (n && !idx.has(n)) idx.set(n, i); });
  const out: [number, number][] = [];
  for (const [a, b] of EDGE_NAMES) {
    const ia = idx.get(a), ib = idx.get(b);
    if (ia !== undefined && ib !== undefined) out.push([ia, ib]);
  }
  return out;
}

/** Index pairs into the result's joint list for bones (parent chain approximated by edges). */
export function resultEdges(jointNames: string[] = RESULT_JOINTS): [number, number][] {
  const e = edgesFor(jointNames);
  const idx = (n: string) => jointNames.indexOf(n);
  // the trunk and head, which the landmark edges do not join
  const extra: [string, string][] = [['pelvis', 'spine'], ['spine', 'chest'], ['chest', 'neck'], ['neck', 'head'],
    ['head', 'head_top'], ['pelvis', 'l_hip'], ['pelvis', 'r_hip'], ['neck', 'l_shoulder'], ['neck', 'r_shoulder'],
    ['l_ankle', 'l_toe'], ['r_ankle', 'r_toe']];
  for (const [a, b] of extra) {
    const ia = idx(a), ib = idx(b);
    if (ia >= 0 && ib >= 0 && !e.some(([x, y]) => (x === ia && y === ib) || (x === ib && y === ia))) e.push([ia, ib]);
  }
  return e;
}

/** For each layout keypoint, the index of the same body point among the result's joints (-1: none). */
export function layoutToResult(layout: string, jointNames: string[] = RESULT_JOINTS): number[] {
  return layoutPoints(layout).map((p) => (p ? jointNames.indexOf(p) : -1));
}

export const FOOT_POINTS = sk.foot_points;
