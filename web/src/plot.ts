// Small live plots (uPlot) of one value over the last minute.
import uPlot from 'uplot';

export class LivePlot {
  private xs: number[] = [];
  private ys: number[][];
  private plot: uPlot;
  // `yMax`: the top of the y axis at least (the data widens it), so a flat line reads as such.
  constructor(el: HTMLElement, title: string, series: string[], yMax = 1, private windowS = 60) {
    this.ys = series.map(() => []);
    this.plot = new uPlot({
      title, width: 320, height: 140,
      legend: { show: series.length > 1 },
      scales: { x: { time: true }, y: { range: (_u, min, max) => [Math.min(0, min ?? 0), Math.max(yMax, max ?? 0)] } },
      series: [{}, ...series.map((label, i) => ({ label, stroke: ['#27d', '#d72', '#1a3'][i % 3], width: 1.5 }))],
      axes: [{ size: 30 }, { size: 50 }],
    }, [this.xs, ...this.ys] as uPlot.AlignedData, el);
  }
  push(tUnixS: number, values: (number | null)[]): void {
    if (this.xs.length && tUnixS <= this.xs[this.xs.length - 1]) return;
    this.xs.push(tUnixS);
    values.forEach((v, i) => this.ys[i].push(v as number));
    while (this.xs.length && this.xs[0] < tUnixS - this.windowS) {
      this.xs.shift();
      this.ys.forEach((y) => y.shift());
    }
    this.plot.setData([this.xs, ...this.ys] as uPlot.AlignedData);
  }
  destroy(): void { this.plot.destroy(); }
}

// A plot of whole series against t (seconds from the first sample), e.g. an episode's figures.
export function seriesPlot(el: HTMLElement, title: string, t: number[],
                           series: [string, (number | null)[]][]): uPlot {
  const t0 = t.length ? t[0] : 0;
  return new uPlot({
    title, width: 320, height: 140,
    legend: { show: series.length > 1 },
    scales: { x: { time: false } },
    series: [{ label: 's' }, ...series.map(([label], i) => ({ label, stroke: ['#27d', '#d72', '#1a3'][i % 3], width: 1.5 }))],
    axes: [{ size: 30 }, { size: 50 }],
  }, [t.map((x) => x - t0), ...series.map(([, ys]) => ys)] as uPlot.AlignedData, el);
}
