// Validates a glTF binary with the Khronos glTF validator: node validate.js FILE.glb.
// Prints the issue counts as JSON; exits 1 on any error (2 if the validator itself fails).
const fs = require('fs');
const validator = require('gltf-validator');
const data = new Uint8Array(fs.readFileSync(process.argv[2]));
validator.validateBytes(data).then((report) => {
  const i = report.issues;
  console.log(JSON.stringify({errors: i.numErrors, warnings: i.numWarnings, infos: i.numInfos, hints: i.numHints, messages: i.messages.slice(0, 10)}));
  process.exit(i.numErrors > 0 ? 1 : 0);
}).catch((e) => { console.error(e); process.exit(2); });
