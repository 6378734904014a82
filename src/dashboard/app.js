// Placeholder dashboard (the dashboard engineer replaces this): shows the raw status stream.
const es = new EventSource('/api/events');
es.onmessage = (e) => { document.getElementById('status').textContent = JSON.stringify(JSON.parse(e.data), null, 2); };
