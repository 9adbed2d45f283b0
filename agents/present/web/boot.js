// Unpack the library and the data (gzip, base64) with the browser's own DecompressionStream, then draw.
(async () => {
  const unpack = async (id) => {
    const bytes = Uint8Array.from(atob(document.getElementById(id).textContent), (c) => c.charCodeAt(0));
    const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
    return await new Response(stream).text();
  };
  const library = document.createElement("script");
  library.textContent = await unpack("geomav-library");
  document.head.appendChild(library);
  draw(JSON.parse(await unpack("geomav-data")));
  document.body.setAttribute("data-ready", "1");
})().catch((err) => {
  document.body.setAttribute("data-failed", String(err));
  document.body.prepend(geomav.el("p", { class: "banner bad" }, "This page could not draw: " + err));
  console.error(err);
});
