import { describe, expect, it } from 'vitest';
import { execFileSync } from 'node:child_process';
import { fileURLToPath } from 'node:url';
import { layoutPoints, edgesFor, resultEdges, RESULT_JOINTS, LINK_NAMES } from '../src/skeleton';
import { rotvecToQuat } from '../src/tracks';

describe('one source of truth', () => {
  it('src/generated/ is up to date with shared/schemas (npm run gen)', () => {
    const script = fileURLToPath(new URL('../scripts/gen-types.mjs', import.meta.url));
    expect(() => execFileSync(process.execPath, [script, '--check'], { stdio: 'pipe' })).not.toThrow();
  });
  it('reads layouts, edges and joints from shared/skeleton.json', () => {
    expect(layoutPoints('mediapipe33')).toHaveLength(33);
    expect(layoutPoints('halpe26')).toHaveLength(26);
    expect(layoutPoints('coco17')).toEqual(layoutPoints('halpe26').slice(0, 17));
    const e = edgesFor(layoutPoints('halpe26'));
    expect(e.length).toBeGreaterThan(10);
    for (const [a, b] of e) { expect(a).toBeLessThan(26); expect(b).toBeLessThan(26); }
    expect(RESULT_JOINTS.slice(0, 3)).toEqual(['pelvis', 'l_hip', 'r_hip']);
    expect(LINK_NAMES[0]).toBe('pelvis');
    // every result joint is reached by a bone
    const touched = new Set(resultEdges().flat());
    expect(RESULT_JOINTS.every((_, j) => touched.has(j))).toBe(true);
  });
});

describe('rotation vectors', () => {
  it('axis-angle to x y z w', () => {
    const q = new Float32Array(4);
    rotvecToQuat(0, Math.PI / 2, 0, q, 0);
    expect(q[1]).toBeCloseTo(Math.SQRT1_2, 6);
    expect(q[3]).toBeCloseTo(Math.SQRT1_2, 6);
    rotvecToQuat(0, 0, 0, q, 0);
    expect(Array.from(q)).toEqual([0, 0, 0, 1]);
  });
});
