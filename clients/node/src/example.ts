// IK and a short Teleoperate stream from TypeScript, against a running `elbowroom serve`:
//
//     npm ci && npm run build && npm run example -- 127.0.0.1:50051
//
// The proto is loaded at run time from the repository's proto/ directory (nothing generated).
// Every check below must hold, or the process exits non-zero.

import * as path from "path";
import * as grpc from "@grpc/grpc-js";
import * as loader from "@grpc/proto-loader";

interface Vec3 { x: number; y: number; z: number }
interface Pose { translation: Vec3; rotation: { x: number; y: number; z: number; w: number } }
interface Solution { outcome: string; q: number[]; alpha?: number }

const PROTO = path.resolve(__dirname, "../../../proto/elbowroom/v1/elbowroom.proto");
const definition = loader.loadSync(PROTO, {
  includeDirs: [path.resolve(__dirname, "../../../proto")],
  keepCase: true,
  longs: Number,
  enums: String,
  defaults: true,
  oneofs: true,
});
// eslint-disable-next-line @typescript-eslint/no-explicit-any
const api = (grpc.loadPackageDefinition(definition) as any).elbowroom.v1;

function unary<Req, Res>(client: grpc.Client, method: string, request: Req): Promise<Res> {
  return new Promise((resolve, reject) => {
    // eslint-disable-next-line @typescript-eslint/no-explicit-any
    (client as any)[method](request, { deadline: Date.now() + 10_000 }, (err: grpc.ServiceError | null, res: Res) =>
      err ? reject(err) : resolve(res),
    );
  });
}

function check(ok: boolean, what: string): void {
  if (!ok) {
    throw new Error(`check failed: ${what}`);
  }
}

async function main(addr: string): Promise<void> {
  const creds = grpc.credentials.createInsecure();
  const kinematics = new api.Kinematics(addr, creds);
  const teleop = new api.Teleop(addr, creds);

  // FK of a configuration, then IK at its elbow angle: its own branch gives it back.
  const q = [0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.0];
  const fk = await unary<object, { results: { base_from_flange: Pose; alpha: number; branch: number }[] }>(
    kinematics, "ForwardKinematics", { robot: "iiwa14", configurations: [{ q }] },
  );
  const { base_from_flange: pose, alpha, branch } = fk.results[0];
  const ik = await unary<object, { reachable: boolean; solutions: { branch: number; q: number[] }[] }>(
    kinematics, "InverseKinematics", { robot: "iiwa14", base_from_flange: pose, alpha },
  );
  check(ik.reachable && ik.solutions.length === 8, "eight IK branches");
  const own = ik.solutions.find((s) => s.branch === branch)!;
  const err = Math.max(...own.q.map((v, i) => Math.abs(v - q[i])));
  check(err < 1e-9, `own branch gives q back (error ${err})`);
  console.log(`ik: 8 branches, branch ${branch} gives q back to ${err.toExponential(1)} rad`);

  // A Teleoperate stream seeded at q: ten small steps down, one reply per command, in order.
  const stream = teleop.Teleoperate();
  const replies: { seq: number; solution: Solution }[] = [];
  const done = new Promise<void>((resolve, reject) => {
    // eslint-disable-next-line @typescript-eslint/no-explicit-any
    stream.on("data", (m: any) => {
      if (m.solution) {
        replies.push({ seq: Number(m.solution.seq), solution: m.solution.solution });
        if (replies.length === 10) {
          stream.end();
        }
      }
    });
    stream.on("end", () => resolve());
    stream.on("error", (e: grpc.ServiceError) => (e.code === grpc.status.CANCELLED ? resolve() : reject(e)));
  });
  stream.write({ start: { robot: "iiwa14", seed: q } });
  for (let k = 1; k <= 10; k++) {
    const target: Pose = {
      translation: { ...pose.translation, z: pose.translation.z - 0.001 * k },
      rotation: pose.rotation,
    };
    stream.write({ command: { seq: k, base_from_flange: target, dt: 0.01 } });
  }
  await done;
  check(replies.map((r) => r.seq).join() === "1,2,3,4,5,6,7,8,9,10", "replies in order");
  const outcomes = replies.map((r) => r.solution.outcome);
  check(outcomes.every((o) => o === "OUTCOME_OK"), `every step OK: ${outcomes}`);
  console.log(`teleop: 10 replies in order, ${outcomes.filter((o) => o === "OUTCOME_OK").length} OK`);
  kinematics.close();
  teleop.close();
  console.log("node client: all checks passed");
}

main(process.argv[2] ?? "127.0.0.1:50051").catch((e) => {
  console.error(e);
  process.exit(1);
});
