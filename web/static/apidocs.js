// Starts Swagger UI or ReDoc on /openapi.json (a classic script: the readers' bundles are globals).
// Kept out of the page so the content security policy needs no inline script.
(function start() {
  const root = document.getElementById("apidocs");
  const url = root.dataset.openapi;
  if (root.dataset.reader === "redoc") {
    // No Google fonts: ReDoc falls back to the system fonts.
    const fonts = 'system-ui, -apple-system, "Segoe UI", sans-serif';
    window.Redoc.init(url, {
      theme: { typography: { fontFamily: fonts, headings: { fontFamily: fonts } } },
    }, root, () => { root.dataset.rendered = "true"; });
    return;
  }
  window.SwaggerUIBundle({
    url,
    domNode: root,
    layout: "BaseLayout",
    deepLinking: true,
    showExtensions: true,
    validatorUrl: null, // Swagger's default asks validator.swagger.io: no request leaves the host
    presets: [window.SwaggerUIBundle.presets.apis],
    onComplete: () => { root.dataset.rendered = "true"; },
  });
}());
