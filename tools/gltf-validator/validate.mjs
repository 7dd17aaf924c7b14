// Usage: node tools/gltf-validator/validate.mjs FILE.glb...
// Prints one line per file (errors, warnings) and exits 1 if any file has an error.
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import validator from 'gltf-validator';

let failed = false;
for (const file of process.argv.slice(2)) {
  const bytes = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    externalResourceFunction: (uri) => readFile(path.join(path.dirname(file), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  const { numErrors, numWarnings } = report.issues;
  console.log(`${file}: ${numErrors} errors, ${numWarnings} warnings`);
  for (const message of report.issues.messages) {
    if (message.severity === 0 || process.env.GLTF_VALIDATOR_VERBOSE) {
      console.log(`  [${message.severity === 0 ? 'error' : 'severity ' + message.severity}] ${message.code} ${message.pointer ?? ''}: ${message.message}`);
    }
  }
  if (numErrors > 0) failed = true;
}
process.exit(failed ? 1 : 0);
