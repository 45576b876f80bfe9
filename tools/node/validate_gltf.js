// Validate a .glb/.gltf with the Khronos glTF validator; prints its JSON report on stdout.
// Usage: node tools/node/validate_gltf.js FILE   (exit 0 when the report has no errors, 1 otherwise, 2 on misuse)
'use strict';
const fs = require('fs');
const path = require('path');
const validator = require('gltf-validator');

const file = process.argv[2];
if (!file) {
    console.error('usage: node validate_gltf.js FILE.glb');
    process.exit(2);
}
validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
    uri: path.basename(file),
    maxIssues: 100,
    externalResourceFunction: () => Promise.reject(new Error('external resources are not expected')),
}).then((report) => {
    process.stdout.write(JSON.stringify(report) + '\n');
    process.exit(report.issues.numErrors === 0 ? 0 : 1);
}).catch((error) => {
    console.error('validation failed: ' + error);
    process.exit(2);
});
