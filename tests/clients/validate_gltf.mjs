// Validates OUT/scene.glb with the Khronos glTF-Validator (npm `gltf-validator`, installed by install.sh
// into $SDFEST_CLIENTS_NODE, default $HOME/.cache/sdfest-clients/node).
//
//   node tests/clients/validate_gltf.mjs OUT            (or a path to a .glb)
//
// Prints the report summary and every error/warning (infos and hints are counted, and listed with
// --verbose). Exit status: 0 when numErrors == 0, 1 when the validator reports errors, 2 when the file is
// missing, cannot be parsed at all, or the validator cannot be loaded.
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { createRequire } from 'node:module';

const args = process.argv.slice(2);
const verbose = args.includes('--verbose');
const target = args.find((a) => !a.startsWith('--'));
if (!target) {
  console.error('usage: validate_gltf.mjs OUT_DIR|FILE.glb [--verbose]');
  process.exit(2);
}
const glbPath = fs.existsSync(target) && fs.statSync(target).isDirectory()
  ? path.join(target, 'scene.glb')
  : target;
if (!fs.existsSync(glbPath)) {
  console.error(`validate_gltf: FAIL: ${glbPath} does not exist`);
  process.exit(2);
}

function loadValidator() {
  const nodeDir = process.env.SDFEST_CLIENTS_NODE
    || path.join(process.env.SDFEST_CLIENTS_HOME || path.join(os.homedir(), '.cache', 'sdfest-clients'), 'node');
  for (const anchor of [path.join(nodeDir, 'package.json'), import.meta.url]) {
    try {
      return createRequire(anchor)('gltf-validator');
    } catch {
      // try the next place
    }
  }
  console.error(`validate_gltf: cannot load gltf-validator (looked in ${nodeDir}); run tests/clients/install.sh`);
  process.exit(2);
}

const validator = loadValidator();
const bytes = new Uint8Array(fs.readFileSync(glbPath));
let report;
try {
  report = await validator.validateBytes(bytes, {
    uri: path.basename(glbPath),
    maxIssues: 1000,
    // A GLB from the exporter is self-contained: any external reference is itself a defect.
    externalResourceFunction: (uri) => Promise.reject(new Error(`external resource not allowed: ${uri}`)),
  });
} catch (e) {
  console.error(`validate_gltf: FAIL: the validator could not read ${glbPath}: ${e}`);
  process.exit(2);
}

const issues = report.issues;
const info = report.info || {};
console.log(`glTF-Validator ${report.validatorVersion} on ${glbPath}`);
console.log(`  mimeType ${report.mimeType}, version ${info.version}, generator ${info.generator ?? '-'}`);
console.log(`  extensionsUsed: ${(info.extensionsUsed || []).join(', ') || '-'}; `
  + `extensionsRequired: ${(info.extensionsRequired || []).join(', ') || '-'}`);
console.log(`  draw calls ${info.drawCallCount ?? '?'}, triangles ${info.totalTriangleCount ?? '?'}, `
  + `vertices ${info.totalVertexCount ?? '?'}, materials ${info.materialCount ?? '?'}`);
console.log(`  errors ${issues.numErrors}, warnings ${issues.numWarnings}, infos ${issues.numInfos}, hints ${issues.numHints}`
  + (issues.truncated ? ' (truncated)' : ''));
const severityName = ['error', 'warning', 'info', 'hint'];
for (const m of issues.messages) {
  if (m.severity <= 1 || verbose) {
    console.log(`  [${severityName[m.severity] ?? m.severity}] ${m.code} at ${m.pointer ?? m.offset ?? '-'}: ${m.message}`);
  }
}
if (!verbose) {
  const counts = {};
  for (const m of issues.messages) {
    if (m.severity > 1) counts[m.code] = (counts[m.code] || 0) + 1;
  }
  const summary = Object.entries(counts).map(([c, n]) => `${c} x${n}`).join(', ');
  if (summary) console.log(`  infos/hints by code: ${summary}`);
}
if (issues.numErrors > 0) {
  console.error(`validate_gltf: FAIL: ${issues.numErrors} error(s)`);
  process.exit(1);
}
console.log('validate_gltf: OK');
