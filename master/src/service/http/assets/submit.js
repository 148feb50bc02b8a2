// The submit form: the same call and validation as the gRPC Submit; a refusal is shown as the
// service words it.

import { experimentPath, postJSON, setText } from './app.js';

const form = document.getElementById('submit-form');
const error = document.getElementById('submit-error');
const requestId = document.getElementById('request_id');
if (!requestId.value) {
  const random = crypto.getRandomValues(new Uint32Array(1))[0].toString(16);
  requestId.value = `web-${Date.now()}-${random}`;
}

form.addEventListener('submit', async (event) => {
  event.preventDefault();
  error.hidden = true;
  const weight = Number(document.getElementById('weight').value || 1);
  const { ok, data } = await postJSON('/api/experiments', {
    name: document.getElementById('name').value,
    request_id: requestId.value,
    config_toml: document.getElementById('config_toml').value,
    weight,
  });
  if (ok) {
    location.href = experimentPath(data.id);
  } else {
    setText(error, data.error);
    error.hidden = false;
  }
});
