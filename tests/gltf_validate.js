#!/usr/bin/env node
// Validate one .glb or .gltf with the Khronos glTF-Validator and print its JSON report.
// Usage: node tests/gltf_validate.js FILE.glb|FILE.gltf
// Degenerate triangles are raised to errors (severity 0), never hidden.
// Exit: 0 when the report has no errors and no warnings, 1 otherwise, 2 on bad use.
'use strict';

const fs = require('fs');
const path = require('path');

if (process.argv.length !== 3) {
  process.stderr.write('usage: node gltf_validate.js FILE.glb|FILE.gltf\n');
  process.exit(2);
}

let validator;
try {
  validator = require('gltf-validator');
} catch (err) {
  process.stderr.write('gltf-validator is not installed (run npm install)\n');
  process.exit(2);
}

const file = process.argv[2];
let bytes;
try {
  bytes = fs.readFileSync(file);
} catch (err) {
  process.stderr.write(`${file}: ${err.message}\n`);
  process.exit(2);
}

validator
  .validateBytes(new Uint8Array(bytes), {
    uri: path.basename(file),
    format: file.toLowerCase().endsWith('.gltf') ? 'gltf' : 'glb',
    maxIssues: 0,
    writeTimestamp: false,
    severityOverrides: { ACCESSOR_INDEX_TRIANGLE_DEGENERATE: 0 },
  })
  .then((report) => {
    process.stdout.write(JSON.stringify(report, null, 2) + '\n');
    const issues = report.issues || {};
    process.exit(issues.numErrors === 0 && issues.numWarnings === 0 ? 0 : 1);
  })
  .catch((err) => {
    process.stderr.write(`validation failed: ${err}\n`);
    process.exit(2);
  });
