// Modules esbuild loads that TypeScript does not know: CSS (bundled into app.css) and images
// (copied beside it; the import is the image's URL).
declare module '*.css';
declare module '*.png' { const url: string; export default url; }
