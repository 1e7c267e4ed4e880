import { describe, expect, it } from 'vitest';
import { readFileSync } from 'node:fs';
import { linkFrames, centreOfMass, type FkLink } from '../src/fk';
import { rotvecToQuat } from '../src/tracks';

// A few frames of a real reconstruction (tests/fk-fixture.json, from the back end's result file):
// the studio's forward kinematics must put every link origin where the back end's joints are.
const fx = JSON.parse(readFileSync(new URL('./fk-fixture.json', import.meta.url), 'utf8'));

describe('forward kinematics of the body description', () => {
  it('matches the back end (skeleton.fk) at the joint centres', () => {
    const names: string[] = fx.links.map((l: any) => l.name);
    const links: FkLink[] = fx.links.map((l: any) => ({ parent: l.parent ? names.indexOf(l.parent) : -1, offset: l.offset }));
    const L = links.length, Q = L - 1, F = fx.frames.length;
    const rootPos = new Float32Array(fx.root_pos_world.flat());
    const rootQuat = new Float32Array(fx.root_quat_world.flat());
    const jointQuat = new Float32Array(F * Q * 4);
    fx.joint_rotvecs.forEach((fr: number[][], f: number) => fr.forEach((rv, j) => rotvecToQuat(rv[0], rv[1], rv[2], jointQuat, (f * Q + j) * 4)));
    const pos = new Float64Array(L * 3), quat = new Float64Array(L * 4), tmp = new Float64Array(4);
    let checked = 0;
    for (let f = 0; f < F; f++) {
      expect(linkFrames(links, f, rootPos, rootQuat, jointQuat, Q, pos, quat, tmp)).toBe(true);
      fx.joint_names.forEach((name: string, j: number) => {
        const [link, terms] = fx.points[name];
        if (terms.length) return; // a point off its link's origin (toes, head top)
        const i = names.indexOf(link);
        for (let c = 0; c < 3; c++) expect(Math.abs(pos[3 * i + c] - fx.joints_world[f][j][c])).toBeLessThan(2e-4);
        checked++;
      });
    }
    expect(checked).toBeGreaterThan(30);
  });

  it('centre of mass matches the back end (body.com)', () => {
    const names: string[] = fx.links.map((l: any) => l.name);
    const links: FkLink[] = fx.links.map((l: any) => ({ parent: l.parent ? names.indexOf(l.parent) : -1, offset: l.offset }));
    const L = links.length, Q = L - 1, F = fx.frames.length;
    const jointQuat = new Float32Array(F * Q * 4);
    fx.joint_rotvecs.forEach((fr: number[][], f: number) => fr.forEach((rv, j) => rotvecToQuat(rv[0], rv[1], rv[2], jointQuat, (f * Q + j) * 4)));
    const pos = new Float64Array(L * 3), quat = new Float64Array(L * 4), tmp = new Float64Array(4), com = new Float32Array(3);
    for (let f = 0; f < F; f++) {
      linkFrames(links, f, new Float32Array(fx.root_pos_world.flat()), new Float32Array(fx.root_quat_world.flat()), jointQuat, Q, pos, quat, tmp);
      centreOfMass(fx.links.map((l: any) => l.mass_kg), fx.links.flatMap((l: any) => l.com), pos, quat, com, 0);
      for (let c = 0; c < 3; c++) expect(Math.abs(com[c] - fx.com_world[f][c])).toBeLessThan(5e-4);
    }
  });
});
